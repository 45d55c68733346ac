"""A spoofing node: a second producer that answers each frame of one identifier with its own.

CANopen has no authentication: any node may send on any COB-ID. The attack this models sends,
right after every frame on `after_id` (the victim's RPDO, say), one frame on `can_id` with data
of its choosing, so that a consumer applying the last frame it received applies the spoofer's.
The frames are valid frames: the wire delivers them as any other, and only a node that knows
which identifiers it alone produces can tell (see firmware/supervisor/bus_guard.py).

The node is active in the virtual-time window [start_s, end_s), for at most `max_count` frames.
"""

from __future__ import annotations

import math

from canbench.plant.can.controller import CanController
from canbench.plant.can.message import Frame
from canbench.plant.can.tx_queue_full import TxQueueFull
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.kernel import NS_PER_S


class SpoofingNode:
    """A node on `wire` that sends `data` on `can_id` after each frame on `after_id`."""

    def __init__(
        self,
        wire: CanWire,
        can_id: int,
        after_id: int,
        data: bytes,
        *,
        is_extended_id: bool = False,
        start_s: float = 0.0,
        end_s: float = math.inf,
        max_count: int | None = None,
        name: str = "spoofer",
    ) -> None:
        if end_s < start_s or start_s < 0:
            raise ValueError(f"spoofer: bad window [{start_s}, {end_s}) s")
        self.wire = wire
        self.frame = Frame(can_id, bytes(data), len(data), is_extended_id=is_extended_id)
        self.after_id = after_id
        self.start_ns = round(start_s * NS_PER_S)
        self.end_ns = round(end_s * NS_PER_S) if math.isfinite(end_s) else None
        self.max_count = max_count
        self.controller = wire.attach(CanController(name))
        self.frames_queued = 0
        self.frames_refused = 0
        wire.add_tap(self._after)

    @property
    def frames_sent(self) -> int:
        return self.controller.frames_sent

    def _active(self, now_ns: int) -> bool:
        if now_ns < self.start_ns or (self.end_ns is not None and now_ns >= self.end_ns):
            return False
        return self.max_count is None or self.frames_queued < self.max_count

    def _after(self, event: WireEvent) -> None:
        frame = event.frame
        if event.kind is not WireEventKind.FRAME or frame is None:
            return
        if frame.arbitration_id != self.after_id or event.sender == self.controller.name:
            return
        if not self._active(self.wire.kernel.now_ns):
            return
        try:
            self.controller.send(self.frame)
        except TxQueueFull:  # the victim sends faster than the bus takes the spoofer's frames
            self.frames_refused += 1
            return
        self.frames_queued += 1

    def remove(self) -> None:
        """Take the node off the wire for good."""
        self.wire.remove_tap(self._after)
        self.controller.flush_tx()
        self.wire.detach(self.controller)
