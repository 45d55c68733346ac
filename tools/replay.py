"""Replay a recorded log onto a simulated wire, in virtual time.

Two pacings: `spacing="original"` keeps each frame's offset from the first one (frames are
queued at their recorded instant, so the wire reproduces the original schedule whenever the bus
was not saturated); `spacing="fast"` keeps the TX mailboxes full, so frames follow each other
back to back with only arbitration and intermission between them. Error frames in a log are
counted but not sent: they are the wire's reaction to a fault, not traffic.

The replay tool acknowledges, as the normal-mode interface of a replaying tool does, so a log
replayed onto an empty wire is still delivered; with `listen_only=True` it does not, and the
frames then need another node on the wire (or they end in ACK errors, as on a real bus).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from canbench.plant.can.controller import CanController
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.kernel import NS_PER_S

SPACINGS = ("original", "fast")


class LogReadError(ValueError):
    """A log that cannot be read (missing, unknown format, corrupt line): one clear line."""


@dataclass(slots=True)
class ReplayReport:
    frames_queued: int = 0
    frames_delivered: int = 0
    error_frames_skipped: int = 0
    finished: bool = False


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of a log in any python-can format, with a clear error for a bad file."""
    path = Path(path)
    if not path.is_file():
        raise LogReadError(f"no log file at {path}")
    try:
        reader = can.LogReader(path)
        yield from reader
    except (ValueError, OSError, IndexError, KeyError, can.CanError) as exc:
        raise LogReadError(f"cannot read log {path}: {exc}") from exc


class LogReplayer:
    """A node on `wire` that sends a log's frames again."""

    def __init__(
        self,
        wire: CanWire,
        path: str | Path,
        *,
        spacing: str = "original",
        node_name: str = "replay",
        listen_only: bool = False,
    ) -> None:
        if spacing not in SPACINGS:
            raise ValueError(f"replay spacing must be one of {SPACINGS}, not {spacing!r}")
        self.wire = wire
        self.spacing = spacing
        self.report = ReplayReport()
        # FIFO mailboxes: a replay keeps the log's order rather than re-prioritising by id
        self.controller = wire.attach(CanController(node_name, mailbox_order="fifo"))
        self._frames = read_log(path)
        self._first_log_s: float | None = None
        self._start_ns = wire.kernel.now_ns
        self._next: can.Message | None = None
        wire.add_tap(self._count_delivered, acknowledge=not listen_only)

    def _count_delivered(self, event: WireEvent) -> None:
        if event.kind is WireEventKind.FRAME and event.sender == self.controller.name:
            self.report.frames_delivered += 1

    def start(self) -> ReplayReport:
        if self.spacing == "fast":
            self.wire.add_tap(self._top_up)
            self._fill_mailboxes()
        else:
            self._schedule_next()
        return self.report

    def _take(self) -> can.Message | None:
        for msg in self._frames:
            if msg.is_error_frame:
                self.report.error_frames_skipped += 1
                continue
            return msg
        self.report.finished = True
        return None

    def _send(self, msg: can.Message) -> None:
        msg.is_rx = False
        self.controller.send(msg)
        self.report.frames_queued += 1

    # -- original spacing ---------------------------------------------------------------------
    def _schedule_next(self) -> None:
        msg = self._take()
        if msg is None:
            return
        if self._first_log_s is None:
            self._first_log_s = msg.timestamp
        offset_ns = round((msg.timestamp - self._first_log_s) * NS_PER_S)
        when = max(self._start_ns + offset_ns, self.wire.kernel.now_ns)
        self.wire.kernel.call_at(when, lambda: self._send_and_continue(msg))

    def _send_and_continue(self, msg: can.Message) -> None:
        self._send(msg)
        self._schedule_next()

    # -- as fast as possible ------------------------------------------------------------------
    def _fill_mailboxes(self) -> None:
        while self.controller.pending < self.controller.mailbox_count:
            msg = self._take()
            if msg is None:
                self.wire.remove_tap(self._top_up)
                return
            self._send(msg)

    def _top_up(self, event: WireEvent) -> None:
        if event.sender == self.controller.name:
            self._fill_mailboxes()
