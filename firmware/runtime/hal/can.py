"""The CAN controller peripheral: a `canbench` python-can bus seen the way firmware sees it.

Firmware does not get exceptions from hardware: `send` returns False when the TX mailboxes and
queue are full, and `receive` returns None when the RX FIFO is empty. The FIFO is small, as in
an MCU's message RAM, and counts overruns instead of growing. `data_frame(id, data)` builds the
classic 11-bit data frames firmware sends (a python-can Message, without its constructor's cost).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Final

import can

from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.can.message import data_frame
from canbench.plant.world import World

__all__ = ["CanPeripheral", "data_frame"]
DEFAULT_RX_FIFO_FRAMES: Final = 64


class CanPeripheral:
    def __init__(
        self,
        world: World,
        channel: str,
        node_name: str,
        *,
        rx_fifo_frames: int = DEFAULT_RX_FIFO_FRAMES,
        tx_queue_len: int = 32,
    ) -> None:
        self.world = world
        self.channel = channel
        self.node_name = node_name
        self.rx_fifo_frames = rx_fifo_frames
        self.tx_queue_len = tx_queue_len
        self.bus: CanbenchBus | None = None
        self.tx_dropped = 0
        self.rx_overruns = 0
        self._filters: can.typechecking.CanFilters | None = None

    @property
    def powered(self) -> bool:
        return self.bus is not None

    def power_on(self) -> None:
        if self.bus is None:
            self.bus = CanbenchBus(
                self.channel,
                world=self.world,
                node_name=self.node_name,
                rx_queue_size=self.rx_fifo_frames,
                tx_queue_len=self.tx_queue_len,
                opened_by=__name__,
            )

    def power_off(self) -> None:
        """Reset or power loss: pending frames, filters and error counters are gone."""
        if self.bus is not None:
            self.rx_overruns += self.bus.rx_overruns
            self.bus.shutdown()
            self.bus = None
        self._filters = None

    def set_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self._filters = filters
        if self.bus is not None:
            self.bus.set_filters(filters)

    def send(self, msg: can.Message) -> bool:
        if self.bus is None:
            return False
        try:
            self.bus.send(msg)
        except can.CanOperationError:
            self.tx_dropped += 1
            return False
        return True

    def receive(self) -> can.Message | None:
        return self.bus.recv(0) if self.bus is not None else None

    def drain(self) -> Iterator[can.Message]:
        """Every frame waiting in the RX FIFO, oldest first."""
        while (msg := self.receive()) is not None:
            yield msg

    @property
    def state(self) -> can.BusState | None:
        return self.bus.state if self.bus is not None else None

    @property
    def bus_off(self) -> bool:
        return self.bus is not None and self.bus.state is can.BusState.ERROR

    def configured_filters(self) -> Sequence[can.typechecking.CanFilter] | None:
        return self._filters
