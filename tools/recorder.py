"""Record every frame on a wire, with virtual timestamps, through python-can's log writers.

The file type follows the extension, as `can.Logger` decides it: `.log` (candump -l), `.asc`
(Vector ASCII), `.blf` (Vector binary) and the other formats python-can writes; `.db` goes
through `SqliteLogWriter`, which keeps every frame. Frames are written synchronously from the
wire tap, so the file holds exactly the frames the wire carried. The log is written to a
partial file and renamed onto its path by `close()` (see `output_files`), so the path holds a
complete log or its previous content, never half of one; `close()` is safe to call twice (it
runs on Ctrl-C and SIGTERM too). Beside the log, `NAME.meta.json` records the wire's bitrate
and channel (see `bitrate.py`).

A recorder acknowledges the frames it records, as the normal-mode interface of a logger on a
real bus does (so a lone node being logged is heard); `listen_only=True` records without
acknowledging. Error frames are stamped at their first error flag, when a controller reports
them; frames at their end of frame.
"""

from __future__ import annotations

import errno
import gzip
import io
import json
from pathlib import Path
from typing import TextIO

import can
from can.io.logger import MESSAGE_WRITERS

from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.tools.asc_dates import EpochAscWriter
from canbench.tools.bitrate import sidecar, sidecar_path
from canbench.tools.output_files import OutputFile, atomic_output
from canbench.tools.output_paths import GZIP_FORMATS
from canbench.tools.pcapng import PcapngWriter
from canbench.tools.sqlite_log import SqliteLogWriter

#: Virtual time zero is written as this Unix time, so logs are byte-identical between runs and
#: still carry plausible absolute stamps (2026-01-01T00:00:00Z) for tools that expect them.
DEFAULT_EPOCH_S = 1_767_225_600.0


class LogWriteError(OSError):
    """A log could not be opened or written (read-only folder, full disk): one clear line."""


class WireRecorder:
    """A tap that writes every frame (and error frame) of one wire to a log file."""

    def __init__(
        self,
        wire: CanWire,
        path: str | Path,
        *,
        epoch_s: float = DEFAULT_EPOCH_S,
        include_errors: bool = True,
        listen_only: bool = False,
    ) -> None:
        self.path = Path(path)
        self.wire = wire
        self.epoch_s = epoch_s
        self.include_errors = include_errors
        self.frames_written = 0
        self.error_frames_written = 0
        self._output = OutputFile(self.path)
        try:
            self._writer = open_writer(self._output.write_path, epoch_s, self._metadata())
        except (ValueError, NotImplementedError) as exc:
            self._output.discard()
            raise LogWriteError(errno.EINVAL, f"cannot log to {self.path}: {exc}") from exc
        except OSError as exc:
            self._output.discard()
            raise LogWriteError(exc.errno, f"cannot open log {self.path}: {exc.strerror}") from exc
        self._errors = include_errors and writes_error_frames(self._writer)
        self._open = True
        wire.add_tap(self.on_event, acknowledge=not listen_only)

    def on_event(self, event: WireEvent) -> None:
        if event.kind is WireEventKind.ERROR and not self._errors:
            return
        msg = event.msg
        virtual_s = msg.timestamp  # taps share the event: restore the stamp after writing
        msg.timestamp = self.epoch_s + event.log_ns / 1e9
        try:
            self._writer.on_message_received(msg)
        except OSError as exc:
            self.close(flush=False)
            raise LogWriteError(exc.errno, f"writing log {self.path}: {exc.strerror}") from exc
        finally:
            msg.timestamp = virtual_s
        if event.kind is WireEventKind.FRAME:
            self.frames_written += 1
        else:
            self.error_frames_written += 1

    def close(self, flush: bool = True) -> None:
        if not self._open:
            return
        self._open = False
        self.wire.remove_tap(self.on_event)
        try:
            self._writer.stop()
        except OSError as exc:
            self._output.discard()
            if flush:
                raise LogWriteError(exc.errno, f"closing log {self.path}: {exc.strerror}") from exc
            return
        if not flush:  # a write failed: the target keeps what it had, the error says why
            self._output.discard()
            return
        try:
            self._output.commit()
            self._write_sidecar()
        except OSError as exc:
            raise LogWriteError(exc.errno, f"closing log {self.path}: {exc.strerror}") from exc

    def _metadata(self) -> dict[str, object]:
        return {"bitrate_bps": self.wire.bitrate_bps, "channel": self.wire.name,
                "epoch_s": self.epoch_s}  # fmt: skip

    def _write_sidecar(self) -> None:
        """The wire's bitrate and channel beside the log, for `stats`, `replay` and `decode`
        (not beside a device or pipe written in place)."""
        if self._output.in_place:
            return
        meta = sidecar(self.path, **self._metadata())  # type: ignore[arg-type]
        with atomic_output(sidecar_path(self.path)) as partial:
            partial.write_text(json.dumps(meta, indent=2) + "\n")

    def __enter__(self) -> WireRecorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def writes_error_frames(writer: can.io.generic.MessageWriter) -> bool:
    """python-can's TRC writer has no error frames (it warns once per frame): leave them out."""
    return not isinstance(writer, can.TRCWriter)


def open_writer(
    path: Path, epoch_s: float, metadata: dict[str, object]
) -> can.io.generic.MessageWriter:
    """The writer for `path`'s format: python-can's, or canbench's for `.db` (every frame),
    `.asc` (dated from the epoch in UTC), `.pcapng` (`metadata` in its header) and gzip
    (no name or date in the gzip header)."""
    suffixes = [suffix.lower() for suffix in path.suffixes[-2:]]
    compressed = suffixes[-1:] == [".gz"]
    kind = suffixes[0] if compressed and len(suffixes) == 2 else path.suffix.lower()
    if kind == ".db" and not compressed:
        return SqliteLogWriter(path)
    if kind == ".pcapng" and not compressed:  # the run's metadata in the section header
        return PcapngWriter(path, comment=json.dumps(metadata, sort_keys=True))
    if not compressed:
        return EpochAscWriter(path, epoch_s=epoch_s) if kind == ".asc" else can.Logger(path)
    if kind not in GZIP_FORMATS:
        raise ValueError(f"gzip works on {', '.join(GZIP_FORMATS)} logs only")
    file = _gzip_text(path)
    if kind == ".asc":
        return EpochAscWriter(file, epoch_s=epoch_s)
    return MESSAGE_WRITERS[kind](file=file)


def _gzip_text(path: Path) -> TextIO:
    """A text stream gzipped into `path` with no name and no date in the gzip header (which
    `gzip.open` fills with the file's name and the wall clock): same run, same bytes."""
    raw = open(path, "wb")  # noqa: SIM115 - closed with the stream, below
    packed = gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0)
    packed.myfileobj = raw  # GzipFile closes a file it opened itself: make it own this one
    return io.TextIOWrapper(packed, encoding="utf-8", newline="")
