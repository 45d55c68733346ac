"""Replay a recorded log onto a simulated wire, in virtual time.

Two pacings: `spacing="original"` keeps each frame's offset from the first one (frames are
queued at their recorded instant, so the wire reproduces the original schedule whenever the bus
was not saturated); `spacing="fast"` keeps the TX mailboxes full, so frames follow each other
back to back with only arbitration and intermission between them. Error frames in a log are
counted but not sent: they are the wire's reaction to a fault, not traffic.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can

from canbench.plant.can.controller import CanController
from canbench.plant.can.wire import CanWire, WireEvent
from canbench.plant.kernel import NS_PER_S
from canbench.tools.log_reader import LogReadError, ReadReport, read_log

__all__ = ["LogReadError", "LogReplayer", "ReplayReport", "read_log"]

SPACINGS = ("original", "fast")


@dataclass(slots=True)
class ReplayReport:
    frames_queued: int = 0
    error_frames_skipped: int = 0
    finished: bool = False


class LogReplayer:
    """A node on `wire` that sends a log's frames again."""

    def __init__(
        self,
        wire: CanWire,
        path: str | Path,
        *,
        spacing: str = "original",
        node_name: str = "replay",
    ) -> None:
        if spacing not in SPACINGS:
            raise ValueError(f"replay spacing must be one of {SPACINGS}, not {spacing!r}")
        self.wire = wire
        self.spacing = spacing
        self.report = ReplayReport()
        # FIFO mailboxes: a replay keeps the log's order rather than re-prioritising by id
        self.controller = wire.attach(CanController(node_name, mailbox_order="fifo"))
        self.read_report = ReadReport(Path(path))
        self._frames = read_log(path, self.read_report)
        self._first_log_s: float | None = None
        self._start_ns = wire.kernel.now_ns
        self._next: can.Message | None = None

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
