"""Checks of a wire's traffic against its DBC, as CANoe's test modules run them beside a test.

For every frame: its identifier is in the DBC, its payload fits the message, each signal lies
in its DBC range; for every message with a `GenMsgCycleTime`: no gap between two of its frames
longer than the cycle time by more than the tolerance (too slow, or stopped: checked up to the
end of the watch as well), and for `GenMsgSendType` Cyclic none shorter by more than the
tolerance (a cyclic-and-on-change message may come early). Error frames are the wire's, not a
DBC matter, and are left out; remote frames are checked for their identifier only.

A violation keeps the frames around it (before and after, decoded), so a failing test shows
what the wire carried. The same checks run on a live wire (`WireChecks`, the pytest plugin's
`canbench_checks`) and on a log (`canbench check LOG`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import can
from cantools.database import Database, Message

from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.tools.decode import decode_frame, find_message, may_be_short

CYCLIC = "Cyclic"
DEFAULT_TOLERANCE = 0.1  # assumed: CANoe's cycle-time checks are set to +-10 % most often
CONTEXT_FRAMES = 5
MAX_KEPT = 100  # violations kept whole; the rest are counted


@dataclass
class Violation:
    kind: str  # unknown id, malformed, out of range, cycle too long, cycle too short, stopped
    time_s: float
    message: str
    detail: str
    before: list[str] = field(default_factory=list)
    after: list[str] = field(default_factory=list)

    def describe(self) -> str:
        lines = [f"{self.kind} at {self.time_s:.6f} s: {self.message}: {self.detail}"]
        if self.before or self.after:
            lines.append("frames around it:")
            lines += [f"  {line}" for line in self.before]
            lines += [f"  {line}" for line in self.after]
        return "\n".join(lines)


@dataclass(frozen=True)
class _Cycle:
    name: str
    period_s: float
    cyclic: bool  # too early is a violation too


class DbcChecks:
    """Feed frames in time order (`feed`), then `finish(end_s)`; `violations` by time."""

    def __init__(
        self,
        db: Database,
        *,
        tolerance: float = DEFAULT_TOLERANCE,
        ignore: Iterable[str | int] = (),
        periods_s: dict[str, float] | None = None,
    ) -> None:
        if not 0 <= tolerance < 1:
            raise ValueError(f"tolerance must lie in [0, 1), got {tolerance}")
        self.db = db
        self.tolerance = tolerance
        self._ignored = set(ignore)
        self._cycles = self._cycle_table(db, periods_s or {})
        self._last_s: dict[int, float] = {}
        self._recent: deque[can.Message] = deque(maxlen=CONTEXT_FRAMES)
        #: violations still collecting the frames after them, with how many they still want
        self._open: list[list[Any]] = []
        self.violations: list[Violation] = []
        self.count = 0
        self.frames = 0

    def _cycle_table(self, db: Database, periods_s: dict[str, float]) -> dict[int, _Cycle]:
        names = {m.name for m in db.messages}
        unknown = sorted(set(periods_s) - names)
        if unknown:
            raise ValueError(f"no message {unknown[0]!r} in the DBC to give a period")
        table = {}
        for m in db.messages:
            period_s = periods_s.get(m.name, (m.cycle_time or 0) / 1000.0)
            if period_s > 0:
                table[m.frame_id] = _Cycle(m.name, period_s, m.send_type == CYCLIC)
        return table

    def _skipped(self, message: Message | None, frame_id: int) -> bool:
        return frame_id in self._ignored or (message is not None and message.name in self._ignored)

    # -- feeding ------------------------------------------------------------------------------
    def feed(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        self.frames += 1
        self._fill_after(msg)
        self._recent.append(msg)
        message = find_message(self.db, msg.arbitration_id, msg.is_extended_id)
        if self._skipped(message, msg.arbitration_id):
            return
        if message is None:
            id_text = f"{msg.arbitration_id:#x}"
            self._report("unknown id", msg.timestamp, id_text, "not in the DBC")
            return
        if not msg.is_remote_frame:
            self._check_payload(message, msg)
        self._check_cycle(msg)

    def _check_payload(self, message: Message, msg: can.Message) -> None:
        data = bytes(msg.data)
        try:
            values = message.decode(
                data, decode_choices=False, allow_truncated=may_be_short(message, data)
            )
        except Exception as exc:  # cantools.DecodeError and struct/bitstruct errors alike
            self._report("malformed", msg.timestamp, message.name, str(exc))
            return
        for signal in message.signals:
            value = values.get(signal.name)
            if not isinstance(value, int | float):
                continue
            low, high = signal.minimum, signal.maximum
            if (low is not None and value < low) or (high is not None and value > high):
                where = f"{signal.name} = {value} {signal.unit or ''}".rstrip()
                self._report("out of range", msg.timestamp, message.name, f"{where}, DBC range "
                             f"[{low}, {high}]")  # fmt: skip

    def _check_cycle(self, msg: can.Message) -> None:
        cycle = self._cycles.get(msg.arbitration_id)
        if cycle is None:
            return
        last_s = self._last_s.get(msg.arbitration_id)
        self._last_s[msg.arbitration_id] = msg.timestamp
        if last_s is None:
            return
        gap_s = msg.timestamp - last_s
        if gap_s > cycle.period_s * (1 + self.tolerance):
            kind = "cycle too long"
        elif cycle.cyclic and gap_s < cycle.period_s * (1 - self.tolerance):
            kind = "cycle too short"
        else:
            return
        detail = (
            f"period {gap_s * 1e3:.3f} ms, DBC {cycle.period_s * 1e3:g} ms +-{self.tolerance:.0%}"
        )
        self._report(kind, msg.timestamp, cycle.name, detail)

    def finish(self, end_s: float) -> list[Violation]:
        """Messages that stopped before `end_s`; then every violation, by time."""
        for frame_id, last_s in self._last_s.items():
            cycle = self._cycles[frame_id]
            due_s = last_s + cycle.period_s * (1 + self.tolerance)
            if due_s < end_s:
                detail = f"no frame since {last_s:.6f} s (DBC cycle {cycle.period_s * 1e3:g} ms)"
                self._report("stopped", due_s, cycle.name, detail, context=False)
        self._open.clear()
        self.violations.sort(key=lambda v: v.time_s)
        return self.violations

    # -- reports ------------------------------------------------------------------------------
    def _report(
        self, kind: str, time_s: float, message: str, detail: str, context: bool = True
    ) -> None:
        self.count += 1
        if len(self.violations) >= MAX_KEPT:
            return
        violation = Violation(kind, time_s, message, detail)
        if context:
            violation.before = [self._line(m) for m in self._recent]
            self._open.append([violation, CONTEXT_FRAMES])
        self.violations.append(violation)

    def _fill_after(self, msg: can.Message) -> None:
        """The frames after each open violation (called before `msg` is checked itself)."""
        for entry in self._open:
            entry[0].after.append(self._line(msg))
            entry[1] -= 1
        self._open = [entry for entry in self._open if entry[1] > 0]

    def _line(self, msg: can.Message) -> str:
        return decode_frame(self.db, msg).format()

    def first(self) -> Violation | None:
        return self.violations[0] if self.violations else None

    def summary(self) -> str:
        first = self.first()
        if first is None:
            return f"DBC checks: {self.frames} frames, no violation"
        more = f" ({self.count - 1} more)" if self.count > 1 else ""
        return f"DBC checks: {self.count} violation(s){more}; the first:\n{first.describe()}"


class WireChecks:
    """`DbcChecks` on a live wire: a passive tap (it acknowledges nothing) from now on."""

    def __init__(self, wire: CanWire, db: Database, **options: Any) -> None:
        self.wire = wire
        self.checks = DbcChecks(db, **options)
        self._watching = True
        wire.add_tap(self._on_event, acknowledge=False)

    def _on_event(self, event: WireEvent) -> None:
        if event.kind is WireEventKind.FRAME:
            self.checks.feed(event.msg)

    def finish(self) -> list[Violation]:
        """Stop watching; the violations up to the wire's present instant, by time."""
        if self._watching:
            self._watching = False
            self.wire.remove_tap(self._on_event)
            self.checks.finish(self.wire.kernel.now_s)
        return self.checks.violations

    @property
    def violations(self) -> list[Violation]:
        return self.checks.violations
