"""Record every frame on a wire, with virtual timestamps, through python-can's log writers.

The file type follows the extension, as `can.Logger` decides it: `.log` (candump -l), `.asc`
(Vector ASCII), `.blf` (Vector binary) and the other formats python-can writes. Frames are
written synchronously from the wire tap, so the file holds exactly the frames the wire carried;
`close()` flushes and is safe to call twice (it runs on Ctrl-C and SIGTERM too).

A recorder acknowledges the frames it records, as the normal-mode interface of a logger on a
real bus does (so a lone node being logged is heard); `listen_only=True` records without
acknowledging. Error frames are stamped at their first error flag, when a controller reports
them; frames at their end of frame.
"""

from __future__ import annotations

import errno
from datetime import datetime
from pathlib import Path

import can

from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind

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
        try:
            self._writer = can.Logger(self.path)
        except ValueError as exc:
            raise LogWriteError(errno.EINVAL, f"cannot log to {self.path}: {exc}") from exc
        except OSError as exc:
            raise LogWriteError(exc.errno, f"cannot open log {self.path}: {exc.strerror}") from exc
        if isinstance(self._writer, can.ASCWriter):
            _date_asc_header(self._writer, epoch_s)
        self._open = True
        wire.add_tap(self.on_event, acknowledge=not listen_only)

    def on_event(self, event: WireEvent) -> None:
        if event.kind is WireEventKind.ERROR and not self.include_errors:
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
            if flush:
                raise LogWriteError(exc.errno, f"closing log {self.path}: {exc.strerror}") from exc

    def __enter__(self) -> WireRecorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _date_asc_header(writer: can.ASCWriter, epoch_s: float) -> None:
    """python-can dates an ASC header with the wall clock: write it again dated with the virtual
    epoch, so a seed's logs are byte-identical (nothing else is in the file yet)."""
    date = writer._format_header_datetime(datetime.fromtimestamp(epoch_s))
    writer.file.seek(0)
    writer.file.truncate()
    writer.file.write(f"date {date}\nbase hex  timestamps absolute\ninternal events logged\n")
