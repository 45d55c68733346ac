"""The CAN controller peripheral: the node's `CanController` on the wire, as firmware sees it.

The peripheral is the same controller model a `canbench` python-can bus sits on (TX mailboxes,
the software TX queue, acceptance filters, fault confinement), with the small RX FIFO of an
MCU's message RAM in front of it instead of python-can's receive queue: firmware reads its
hardware's registers, not a python-can bus, so its frames skip that layer's Python (7 % of a
gripper bench's instructions).

Firmware does not get exceptions from hardware: `send` returns False when the frame is
malformed or the TX mailboxes and queue are full, and `receive` returns None when the RX FIFO is
empty. The FIFO counts overruns instead of growing. Firmware calls the peripheral from its
tasks, inside kernel events. Frames are `Frame`s (plant/can/message.py), not python-can
Messages: `data_frame(id, data)` builds the classic 11-bit data frames firmware sends, and
`send` takes a Message too (tests, tools); a handler that reads frames takes a `CanFrame`,
which either satisfies.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Final

import can

from canbench.plant.can.controller import CanController, acceptance_filters
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.can.message import CanFrame, Frame, data_frame, frame_of
from canbench.plant.world import World

__all__ = ["CanFrame", "CanPeripheral", "Frame", "data_frame"]
DEFAULT_RX_FIFO_FRAMES: Final = 64
TX_MAILBOXES: Final = 3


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
        if rx_fifo_frames < 1:
            raise ValueError(f"node {node_name!r}: the RX FIFO needs at least one frame")
        self.world = world
        self.channel = channel
        self.node_name = node_name
        self.rx_fifo_frames = rx_fifo_frames
        self.tx_queue_len = tx_queue_len
        #: the controller while powered (a reset or power loss takes it off the wire)
        self.controller: CanController | None = None
        self._fifo: deque[Frame] = deque()
        self.tx_dropped = 0
        self.rx_overruns = 0
        #: the RX interrupt: called after a frame entered the FIFO (C firmware's rx callback)
        self.rx_interrupt: Callable[[], None] | None = None
        self._filters: can.typechecking.CanFilters | None = None

    @property
    def powered(self) -> bool:
        return self.controller is not None

    def power_on(self) -> None:
        if self.controller is not None:
            return
        controller = CanController(
            self.node_name, mailboxes=TX_MAILBOXES, tx_queue_len=self.tx_queue_len
        )
        controller.set_filters(acceptance_filters(self._filters))
        controller.add_rx_handler(self._on_frame)
        with self.world.kernel.lock:
            self.world.wire(self.channel).attach(controller)
        self.controller = controller

    def power_off(self) -> None:
        """Reset or power loss: pending frames, filters and error counters are gone."""
        controller = self.controller
        if controller is not None and controller.wire is not None:
            with self.world.kernel.lock:
                controller.wire.detach(controller)
        self.controller = None
        self._fifo.clear()
        self._filters = None
        self.rx_interrupt = None

    def set_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self._filters = filters
        if self.controller is not None:
            self.controller.set_filters(acceptance_filters(filters))

    def send(self, msg: Frame | can.Message) -> bool:
        """Queue a classic CAN frame; False if off, malformed or no room (counted)."""
        controller = self.controller
        if controller is None:
            return False
        try:
            if not isinstance(msg, Frame):
                if msg.is_error_frame:
                    raise ValueError("error frames are the wire's, a controller cannot send one")
                msg = frame_of(msg)
            if msg.is_fd:
                raise ValueError("a CAN 2.0 controller sends classic frames only")
            controller.send(msg)
        except (ValueError, TypeError, can.CanOperationError):  # malformed, or TX queue full
            self.tx_dropped += 1
            return False
        return True

    def _on_frame(self, frame: Frame) -> None:
        if len(self._fifo) >= self.rx_fifo_frames:
            self.rx_overruns += 1  # the message RAM is full: the frame is lost, and counted
            return
        self._fifo.append(frame)
        if self.rx_interrupt is not None:
            self.rx_interrupt()

    def receive(self) -> Frame | None:
        """The oldest frame in the RX FIFO, None if it is empty."""
        return self._fifo.popleft() if self._fifo else None

    def drain(self) -> list[Frame]:
        """Every frame waiting in the RX FIFO, oldest first (it is empty afterwards)."""
        frames = list(self._fifo)
        self._fifo.clear()
        return frames

    @property
    def state(self) -> ErrorState | None:
        """The controller's fault-confinement state (its status register), None off the wire."""
        return self.controller.state if self.controller is not None else None

    @property
    def bus_off(self) -> bool:
        return self.controller is not None and self.controller.counters.bus_off

    def configured_filters(self) -> Sequence[can.typechecking.CanFilter] | None:
        return self._filters
