"""`send_periodic` on a served wire: the cyclic task runs in the server, on its virtual clock,
as `VirtualCyclicSendTask` runs in-process (a wall-clock thread would send a SYNC every 5 ms of
wall time, whatever virtual time does)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import can
from can.broadcastmanager import (
    LimitedDurationCyclicSendTaskABC,
    ModifiableCyclicTaskABC,
    RestartableCyclicTaskABC,
)

from canbench.busdrivers.serve_protocol import PERIODIC, PERIODIC_STOP, pack
from canbench.plant.kernel import NS_PER_S

if TYPE_CHECKING:
    from canbench.busdrivers.served_bus import ServedBus

_task_numbers = itertools.count(1)


class ServedCyclicSendTask(
    LimitedDurationCyclicSendTaskABC, ModifiableCyclicTaskABC, RestartableCyclicTaskABC
):
    """Its messages in turn, one per period, sent by the server's copy of this node."""

    def __init__(
        self,
        bus: ServedBus,
        messages: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
    ) -> None:
        super().__init__(messages, period, duration)
        self.bus = bus
        self.number = next(_task_numbers)
        self.running = False

    def start(self) -> None:
        duration_ns = -1 if self.duration is None else round(self.duration * NS_PER_S)
        frames = [self.bus.wire_frame(msg) for msg in self.messages]
        self.bus.write(pack([PERIODIC, self.number, round(self.period * NS_PER_S), duration_ns,
                             frames]))  # fmt: skip
        self.running = True

    def stop(self) -> None:
        if self.running and not self.bus.ended:
            self.running = False
            self.bus.write(pack([PERIODIC_STOP, self.number]))

    def modify_data(self, messages: Sequence[can.Message] | can.Message) -> None:
        super().modify_data(messages)
        if self.running:
            self.start()  # the server replaces the task of the same number
