"""Frame-level fault injection on a wire: drop, corrupt or delay frames chosen by a selector.

- drop: the frame occupies the bus and is acknowledged, but the chosen receivers (or all) lose
  it, as a receiver FIFO overrun would;
- corrupt: a disturbance inverts one bit part-way through the frame, as every node sees it
  (or, with `receivers`, only those receivers: a local disturbance); the error signalling
  follows bit by bit, the error counters move, and the sender retransmits automatically;
- delay: the frame is held in its sender for a while before it may arbitrate.

Selectors pick frames by identifier, sender, a virtual-time window and a probability; every
random choice comes from the wire's seeded stream, so a fault run replays exactly.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np

from canbench.plant.can.controller import TxRequest
from canbench.plant.kernel import NS_PER_S, seconds_to_ns

#: A corruption is detected no later than the CRC delimiter: the last 10 bits of a frame (ACK
#: slot and delimiter, EOF, intermission are 12) are never the error point.
_TRAILER_BITS: Final = 12


class FaultKind(Enum):
    DROP = "drop"
    CORRUPT = "corrupt"
    DELAY = "delay"


@dataclass(frozen=True)
class FrameSelector:
    """Which frames a fault applies to. Every field narrows the selection."""

    can_ids: frozenset[int] | None = None
    sender: str | None = None
    start_s: float = 0.0
    end_s: float = math.inf
    probability: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"fault probability must be in [0, 1], got {self.probability}")
        if self.end_s < self.start_s:
            raise ValueError(f"fault window ends ({self.end_s} s) before it starts")

    def matches(self, request: TxRequest, sender: str, now_ns: int) -> bool:
        if self.can_ids is not None and request.frame.arbitration_id not in self.can_ids:
            return False
        if self.sender is not None and self.sender != sender:
            return False
        now_s = now_ns / NS_PER_S
        return self.start_s <= now_s < self.end_s


@dataclass(frozen=True)
class FrameFault:
    kind: FaultKind
    selector: FrameSelector = FrameSelector()
    delay_s: float = 0.0
    receivers: frozenset[str] | None = None
    max_count: int | None = None

    def __post_init__(self) -> None:
        if self.kind is FaultKind.DELAY and not self.delay_s > 0:
            raise ValueError("a delay fault needs a positive delay_s")
        if self.max_count is not None and self.max_count < 1:
            raise ValueError("max_count must be at least 1")


class Verdict:
    """What the fault rules decided for one transmission attempt."""

    #: the error flag of a disturbance seen by every node would start here: the bit after
    #: the inverted one
    def __init__(
        self,
        corrupt_at_bit: int | None = None,
        seen_by: frozenset[str] | None = None,
        drop_for: frozenset[str] | None = None,
    ) -> None:
        self.corrupt_at_bit = corrupt_at_bit
        self.seen_by = seen_by
        self.drop_for = drop_for


_CLEAN: Final = Verdict()


class WireFaults:
    """The active frame faults of one wire and how often each has struck."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._faults: list[FrameFault] = []
        self._delays = 0
        self.applied: dict[FrameFault, int] = {}

    @property
    def has_delays(self) -> bool:
        """True while any delay fault is active (the wire skips delay checks otherwise)."""
        return self._delays > 0

    @property
    def active(self) -> tuple[FrameFault, ...]:
        return tuple(self._faults)

    def add(self, fault: FrameFault) -> FrameFault:
        self._faults.append(fault)
        self._delays += fault.kind is FaultKind.DELAY
        self.applied.setdefault(fault, 0)
        return fault

    def remove(self, fault: FrameFault) -> None:
        if fault in self._faults:
            self._faults.remove(fault)
            self._delays -= fault.kind is FaultKind.DELAY

    def clear(self) -> None:
        self._faults.clear()
        self._delays = 0

    def count(self, kind: FaultKind) -> int:
        return sum(n for fault, n in self.applied.items() if fault.kind is kind)

    def _strikes(self, fault: FrameFault, request: TxRequest, sender: str, now_ns: int) -> bool:
        if fault.max_count is not None and self.applied[fault] >= fault.max_count:
            return False
        if not fault.selector.matches(request, sender, now_ns):
            return False
        p = fault.selector.probability
        if p < 1.0 and self._rng.random() >= p:
            return False
        self.applied[fault] += 1
        return True

    def release_ns(self, request: TxRequest, sender: str, now_ns: int) -> int:
        """The earliest time `request` may arbitrate, after any delay fault."""
        if request.not_before_ns < 0:
            request.not_before_ns = 0
            for fault in self._faults:
                if fault.kind is FaultKind.DELAY and self._strikes(fault, request, sender, now_ns):
                    request.not_before_ns = now_ns + seconds_to_ns(fault.delay_s)
                    break
        return request.not_before_ns

    def judge(self, request: TxRequest, sender: str, now_ns: int) -> Verdict:
        if not self._faults:
            return _CLEAN
        for fault in self._faults:
            if fault.kind is FaultKind.CORRUPT and self._strikes(fault, request, sender, now_ns):
                last = max(2, request.bits.total_bits - _TRAILER_BITS)
                bit = int(self._rng.integers(1, last))
                return Verdict(corrupt_at_bit=bit, seen_by=fault.receivers or None)
        for fault in self._faults:
            if fault.kind is FaultKind.DROP and self._strikes(fault, request, sender, now_ns):
                return Verdict(drop_for=fault.receivers or frozenset())
        return _CLEAN
