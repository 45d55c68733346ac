"""Read a log as untrusted input: skip and count what does not parse, say where a file ends early.

Every reader of the command line (decode, stats, replay) and of the pytest plugin goes through
`read_log`. python-can's readers stop at the first line they cannot parse and trust every field
they do parse; here:

- text logs (`.log`, `.asc`, `.csv`, `.trc`, also gzipped) are fed to python-can one line at a
  time, each line at most MAX_LINE_BYTES long; a line python-can raises on is counted and
  skipped, and the reader starts again after it with the header lines it had already seen;
- BLF files are checked against their own header: a file shorter than the size its header
  records, fewer objects than it counts, or a container that stops parsing is reported with
  the byte where it stops being readable;
- every frame is checked against what a CAN controller can send (identifier range, classic or
  FD payload length, a finite timestamp); a frame no controller sends is counted, not passed on.

What is skipped is counted in a `ReadReport`, never raised. A file with nothing readable in it
(not a log at all, or the wrong format for its extension) is a `LogReadError`: one line.
"""

from __future__ import annotations

import gzip
import logging
import math
import sqlite3
import struct
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from can.io.blf import FILE_HEADER_STRUCT, BLFParseError

from canbench.plant.can.bitstream import FrameBits, FrameError, frame_bits
from canbench.tools.asc_dates import asc_start_s

MAX_LINE_BYTES = 4096  # an FD frame's longest ASC line is under 500 characters
MAX_PROBLEMS_KEPT = 5  # the first few reasons are shown; the count covers all
PYTHON_CAN_IO_LOGGER = "can.io"
TEXT_READERS = {
    ".log": can.CanutilsLogReader,
    ".asc": can.ASCReader,
    ".csv": can.CSVReader,
    ".trc": can.TRCReader,
}
#: the line a complete file of the format ends with (lower case)
TEXT_FOOTERS = {can.ASCReader: "end triggerblock"}
READ_ERRORS = (ValueError, IndexError, KeyError, TypeError, struct.error, can.CanError)


class LogReadError(ValueError):
    """A log that cannot be read at all (missing, unknown format, nothing parses): one line."""


@dataclass
class ReadReport:
    """What reading a log skipped: malformed records and frames, and where the file stopped."""

    path: Path
    frames: int = 0
    malformed: int = 0
    problems: list[str] = field(default_factory=list)
    truncated: str | None = None

    def skip(self, where: str, reason: str) -> None:
        self.malformed += 1
        if len(self.problems) < MAX_PROBLEMS_KEPT:
            self.problems.append(printable(f"{where}: {reason}"))

    def warnings(self) -> list[str]:
        """One line per kind of trouble, for stderr; empty for a clean log."""
        lines = []
        if self.malformed:
            first = self.problems[0] if self.problems else ""
            lines.append(f"{self.path}: skipped {self.malformed} malformed (first: {first})")
        if self.truncated:
            lines.append(f"{self.path}: {printable(self.truncated)}")
        return lines


def printable(text: str) -> str:
    """`text` on one line: a reason quoting a broken file's bytes must not break the line."""
    return "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in text)


def message_frame_bits(msg: can.Message) -> FrameBits:
    """The exact wire bits of a python-can Message (raises FrameError for impossible frames)."""
    return frame_bits(
        msg.arbitration_id,
        msg.data if msg.data is not None else b"",
        is_extended=bool(msg.is_extended_id),
        is_remote=bool(msg.is_remote_frame),
        dlc=msg.dlc,
        is_fd=bool(msg.is_fd),
        bitrate_switch=bool(msg.bitrate_switch),
        error_state_indicator=bool(msg.error_state_indicator),
    )


def frame_problem(msg: can.Message) -> str | None:
    """Why no CAN controller could have sent `msg`, or None: the wire's own frame rules
    (`frame_bits`: identifier range, payload length against DLC, classic or FD)."""
    stamp = msg.timestamp
    if not isinstance(stamp, int | float) or not math.isfinite(stamp):
        return f"timestamp {stamp!r}"
    if msg.is_error_frame:
        return None
    try:
        message_frame_bits(msg)
    except (FrameError, TypeError, ValueError, OverflowError) as exc:
        return str(exc) or type(exc).__name__
    return None


class _ReaderLog(logging.Handler):
    """python-can's readers log what they skip (a TRC line, a BLF container): count it as
    skipped instead of letting it reach stderr as an unformatted line."""

    def __init__(self, report: ReadReport) -> None:
        super().__init__(logging.WARNING)
        self.report = report

    def emit(self, record: logging.LogRecord) -> None:
        self.report.skip("reader", record.getMessage()[:120])


@contextmanager
def _python_can_warnings(report: ReadReport) -> Iterator[None]:
    logger = logging.getLogger(PYTHON_CAN_IO_LOGGER)
    handler, propagate = _ReaderLog(report), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def read_log(path: str | Path, report: ReadReport | None = None) -> Iterator[can.Message]:
    """The well-formed frames of a log in any python-can format; what is skipped goes into
    `report`. Raises LogReadError for a missing file or one with nothing readable in it."""
    path = Path(path)
    report = report if report is not None else ReadReport(path)
    if not path.is_file():
        raise LogReadError(f"no log file at {path}")
    with _python_can_warnings(report):
        yield from _checked(path, report)
    if report.frames == 0 and (report.malformed or report.truncated):
        reason = report.problems[0] if report.problems else report.truncated
        raise LogReadError(f"cannot read log {path}: nothing readable ({reason})")


def _checked(path: Path, report: ReadReport) -> Iterator[can.Message]:
    for msg in _raw_messages(path, report):
        problem = frame_problem(msg)
        if problem is None:
            report.frames += 1
            yield msg
        else:
            report.skip(f"frame {report.frames + report.malformed + 1}", problem)


def _raw_messages(path: Path, report: ReadReport) -> Iterator[can.Message]:
    suffixes = [s.lower() for s in path.suffixes[-2:]]
    compressed = suffixes[-1:] == [".gz"]
    kind = suffixes[0] if compressed and len(suffixes) == 2 else path.suffix.lower()
    if kind in TEXT_READERS:
        yield from _text_messages(path, compressed, TEXT_READERS[kind], report)
    elif compressed:
        raise LogReadError(f"cannot read log {path}: gzip works on text logs only")
    elif kind == ".blf":
        yield from _blf_messages(path, report)
    elif kind == ".db":
        yield from _sqlite_messages(path, report)
    else:
        yield from _other_messages(path, report)


# -- text formats --------------------------------------------------------------------------------
class LineSource:
    """Lines of a file for a python-can text reader: bounded in length, decoded leniently, and
    replayable from the start of the header after the reader gives up on a line."""

    def __init__(self, stream: Any, report: ReadReport) -> None:
        self.stream = stream
        self.report = report
        self.line_number = 0
        self.header: list[str] = []
        self.in_header = True
        self.last_text = ""  # the last line that is not blank, for formats with a footer
        self._replay: list[str] = []

    def __iter__(self) -> LineSource:
        return self

    def __next__(self) -> str:
        line = self._replay.pop(0) if self._replay else self._read_line()
        if self.in_header:
            self.header.append(line)
        return line

    def _read_line(self) -> str:
        while True:
            raw = self.stream.readline(MAX_LINE_BYTES + 1)
            if not raw:
                raise StopIteration
            self.line_number += 1
            if raw.endswith(b"\n"):
                text = raw.decode("utf-8", errors="replace")
                self.last_text = text if text.strip() else self.last_text
                return text
            if len(raw) <= MAX_LINE_BYTES:  # the file ends inside this line
                self.report.truncated = (
                    f"truncated: the file ends inside line {self.line_number} (no end of line),"
                    " which is left out"
                )
                raise StopIteration
            while raw and not raw.endswith(b"\n"):  # drop the rest of an overlong line
                raw = self.stream.readline(MAX_LINE_BYTES + 1)
            self.report.skip(f"line {self.line_number}", f"longer than {MAX_LINE_BYTES} bytes")

    def restart(self) -> None:
        """Hand out the header again before the rest; a failed header line is dropped."""
        if self.in_header:
            if self.header:
                self.header.pop()  # the line the reader failed on
            self._replay, self.header = self.header, []  # re-recorded as it is handed out
        else:
            self._replay = list(self.header)

    def close(self) -> None:
        """python-can closes its file when done; the stream is closed by `_text_messages`."""


def _text_messages(
    path: Path, compressed: bool, reader_class: type, report: ReadReport
) -> Iterator[can.Message]:
    opener = gzip.open if compressed else open
    with opener(path, "rb") as stream:
        lines = LineSource(stream, report)
        while True:
            where = lines.line_number
            try:
                reader = reader_class(lines)
                start_s: float | None = None
                for msg in reader:
                    if lines.in_header:  # the header ends before the first frame's line
                        lines.in_header = False
                        lines.header.pop()
                    if start_s is None:
                        start_s = asc_start_s(reader) if isinstance(reader, can.ASCReader) else 0.0
                    msg.timestamp += start_s
                    yield msg
                break
            except READ_ERRORS as exc:
                report.skip(f"line {lines.line_number or where}", _reason(exc))
                lines.restart()
            except (EOFError, OSError, zlib.error) as exc:  # a gzip stream that ends early
                report.truncated = f"unreadable after line {lines.line_number}: {_reason(exc)}"
                return
    footer = TEXT_FOOTERS.get(reader_class)
    if footer and lines.line_number and not lines.last_text.lower().startswith(footer):
        report.truncated = report.truncated or (
            f"truncated: no {footer!r} line at the end (the file stops at line {lines.line_number})"
        )


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:120]}" if text else type(exc).__name__


# -- BLF -----------------------------------------------------------------------------------------
def _blf_messages(path: Path, report: ReadReport) -> Iterator[can.Message]:
    size = path.stat().st_size
    if size == 0:
        report.truncated = "empty file (0 bytes): no frames"
        return
    with path.open("rb") as file:
        head = file.read(FILE_HEADER_STRUCT.size)
    if len(head) < FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
        raise LogReadError(f"cannot read log {path}: not a BLF file (no LOGG header)")
    header = FILE_HEADER_STRUCT.unpack(head)
    if header[1] < FILE_HEADER_STRUCT.size:  # python-can would read a negative length
        raise LogReadError(f"cannot read log {path}: not a BLF file (header size {header[1]})")
    recorded_size, object_count = header[10], header[12]
    reader = can.BLFReader(path)
    objects = 0
    try:
        for msg in reader:
            objects += 1
            yield msg
    except (BLFParseError, struct.error, zlib.error, ValueError, OSError) as exc:
        stop = reader.file.tell() if not reader.file.closed else size
        report.truncated = f"unreadable from byte {stop} of {size}: {_reason(exc)}"
    finally:
        reader.stop()
    if report.truncated is None:
        report.truncated = _blf_shortfall(size, recorded_size, object_count, objects)


def _blf_shortfall(size: int, recorded_size: int, object_count: int, objects: int) -> str | None:
    """How a BLF that parsed to its end falls short of its own header, or None."""
    if recorded_size == 0:
        return f"the writer never finished this file (no size in its header); {objects} frames"
    if size < recorded_size:
        return (
            f"truncated: {size} of the {recorded_size} bytes its header records; frames after"
            f" byte {size} are lost ({objects} read, the header counts {object_count})"
        )
    if objects < object_count:
        return f"{objects} of the {object_count} objects its header counts are readable"
    return None


# -- SQLite and the rest -------------------------------------------------------------------------
def _sqlite_messages(path: Path, report: ReadReport) -> Iterator[can.Message]:
    try:
        reader = can.SqliteReader(path)
    except sqlite3.Error as exc:
        raise LogReadError(f"cannot read log {path}: {exc}") from None
    count = 0
    try:
        for msg in reader:
            count += 1
            yield msg
    except (sqlite3.Error, *READ_ERRORS) as exc:
        if count == 0:
            raise LogReadError(f"cannot read log {path}: {_reason(exc)}") from None
        report.truncated = f"unreadable after row {count}: {_reason(exc)}"
    finally:
        reader.stop()


def _other_messages(path: Path, report: ReadReport) -> Iterator[can.Message]:
    """Formats read whole by python-can (`.mf4`, plugins): errors end the read, reported."""
    try:
        reader = can.LogReader(path)
    except (ValueError, NotImplementedError, ImportError) as exc:
        raise LogReadError(f"cannot read log {path}: {_reason(exc)}") from None
    except OSError as exc:
        raise LogReadError(f"cannot read log {path}: {exc.strerror or exc}") from None
    count = 0
    try:
        for msg in reader:
            count += 1
            yield msg
    except (*READ_ERRORS, OSError) as exc:
        if count == 0:
            raise LogReadError(f"cannot read log {path}: {_reason(exc)}") from None
        report.truncated = f"unreadable after frame {count}: {_reason(exc)}"
