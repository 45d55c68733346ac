"""Replay a recorded log onto a simulated wire, in virtual time.

Two pacings: `spacing="original"` keeps each frame's schedule: a frame is queued at its
recorded start of frame (its end-of-frame stamp less its own length at the wire's bitrate), so
at the log's bitrate every frame ends at its recorded offset from the first, to the stamps'
resolution; at a bitrate the log does not fit, frames wait for the bus and each late frame's
lateness is reported (`ReplayReport.late`), and frames the controller cannot take yet wait in
the replayer, never overflowing its TX queue. `spacing="fast"` keeps the TX mailboxes full,
so frames follow each other back to back with only arbitration and intermission between
them. Error frames in a log are counted but not sent: they are the wire's reaction to a fault,
not traffic.

The replay tool acknowledges, as the normal-mode interface of a replaying tool does, so a log
replayed onto an empty wire is still delivered; with `listen_only=True` it does not, and the
frames then need another node on the wire (or they end in ACK errors, as on a real bus).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import can

from canbench.plant.can.controller import CanController
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.kernel import NS_PER_S
from canbench.tools.log_reader import LogReadError, ReadReport, message_frame_bits, read_log

__all__ = ["LateFrame", "LogReadError", "LogReplayer", "ReplayReport", "read_log"]

SPACINGS = ("original", "fast")
#: a frame ending later than its recorded offset by more than the stamps' resolution is late
LATE_TOLERANCE_NS = 1_500


@dataclass(frozen=True, slots=True)
class LateFrame:
    index: int  # position among the replayed frames, from 0
    arbitration_id: int
    is_extended: bool
    recorded_s: float  # end of frame in the log, from the first frame's start
    late_s: float  # replayed end of frame minus recorded


@dataclass(slots=True)
class ReplayReport:
    frames_queued: int = 0
    frames_delivered: int = 0
    error_frames_skipped: int = 0
    finished: bool = False
    frames_on_time: int = 0
    late: list[LateFrame] = field(default_factory=list)


class LogReplayer:
    """A node on `wire` that sends a log's frames again (from a path, or frames already read)."""

    def __init__(
        self,
        wire: CanWire,
        log: str | Path | Iterable[can.Message],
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
        if isinstance(log, str | Path):
            self.read_report = ReadReport(Path(log))
            self._frames = iter(read_log(log, self.read_report))
        else:
            self.read_report = ReadReport(Path("-"))
            self._frames = iter(log)
        self._first_start_s: float | None = None
        self._start_ns = wire.kernel.now_ns
        self._backlog: deque[tuple[can.Message, int]] = deque()  # frame, expected end ns
        self._expected: deque[tuple[can.Message, int]] = deque()  # in the controller, in order
        wire.add_tap(self._on_wire, acknowledge=not listen_only)

    def start(self) -> ReplayReport:
        if self.spacing == "fast":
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

    def _send(self, msg: can.Message, expected_end_ns: int = -1) -> None:
        msg.is_rx = False
        self.controller.send(msg)
        self._expected.append((msg, expected_end_ns))
        self.report.frames_queued += 1

    def _on_wire(self, event: WireEvent) -> None:
        if event.sender != self.controller.name or event.kind is not WireEventKind.FRAME:
            return
        self.report.frames_delivered += 1
        msg, expected_ns = self._expected.popleft()
        if expected_ns >= 0:
            self._judge(msg, expected_ns, event.end_ns)
        if self.spacing == "fast":
            self._fill_mailboxes()
        else:
            self._drain_backlog()

    def _judge(self, msg: can.Message, expected_ns: int, end_ns: int) -> None:
        late_ns = end_ns - expected_ns
        index = self.report.frames_on_time + len(self.report.late)
        if late_ns <= LATE_TOLERANCE_NS:
            self.report.frames_on_time += 1
            return
        recorded_s = (expected_ns - self._start_ns) / NS_PER_S
        self.report.late.append(
            LateFrame(index, msg.arbitration_id, msg.is_extended_id, recorded_s, late_ns / NS_PER_S)
        )

    # -- original spacing ---------------------------------------------------------------------
    def _frame_ns(self, msg: can.Message) -> int:
        bits = message_frame_bits(msg)
        return bits.duration_ns(self.wire.bitrate_bps, self.wire.data_bitrate_bps)

    def _schedule_next(self) -> None:
        msg = self._take()
        if msg is None:
            return
        length_ns = self._frame_ns(msg)
        if self._first_start_s is None:
            self._first_start_s = msg.timestamp - length_ns / NS_PER_S
        # t_start = t_end - length; the first frame starts when the replay does
        end_ns = self._start_ns + round((msg.timestamp - self._first_start_s) * NS_PER_S)
        when = max(end_ns - length_ns, self.wire.kernel.now_ns)
        self.wire.kernel.call_at(when, lambda: self._release(msg, end_ns))

    def _release(self, msg: can.Message, end_ns: int) -> None:
        if self._backlog or not self._room():
            self._backlog.append((msg, end_ns))
        else:
            self._send(msg, end_ns)
        self._schedule_next()

    def _room(self) -> bool:
        controller = self.controller
        return controller.pending < controller.mailbox_count + controller.tx_queue_len

    def _drain_backlog(self) -> None:
        while self._backlog and self._room():
            self._send(*self._backlog.popleft())

    # -- as fast as possible ------------------------------------------------------------------
    def _fill_mailboxes(self) -> None:
        while self.controller.pending < self.controller.mailbox_count:
            msg = self._take()
            if msg is None:
                return
            self._send(msg)

    @property
    def done(self) -> bool:
        """Every frame of the log has left the wire."""
        return self.report.finished and not self._backlog and not self.controller.pending
