"""A node's CAN controller: TX mailboxes, acceptance filters and fault confinement.

The controller sits between a node (firmware HAL, python-can bus) and the wire. Frames go through
a software TX queue (SocketCAN's qdisc) into a few hardware mailboxes; in each arbitration the
controller offers the mailbox frame with the highest priority (lowest identifier, as bxCAN and
most controllers do by default) or the oldest one (`mailbox_order="fifo"`). Received frames pass
the acceptance filters (SocketCAN `can_id`/`can_mask` semantics) before any handler sees them.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Final

import can

from canbench.plant.can.bitstream import (
    FrameBits,
    arbitration_key,
    classic_frame_bits,
    frame_bits,
)
from canbench.plant.can.fault_confinement import ErrorCounters, ErrorState
from canbench.plant.can.message import Frame, frame_of
from canbench.plant.can.tx_queue_full import TxQueueFull
from canbench.plant.faultable import FaultOption, refusal

if TYPE_CHECKING:
    from canbench.plant.can.wire import CanWire

CAN_EFF_MASK: Final = 0x1FFFFFFF
MAILBOX_ORDERS: Final = ("id", "fifo")


#: The faults a CAN controller takes (`check_fault`).
CONTROLLER_FAULTS: Final = ("bus-off", "disconnect")


class ListenOnlyError(ValueError):
    """A frame handed to a listen-only controller, which never transmits."""


class TxRequest:
    """A frame waiting for, or taking part in, arbitration."""

    def __init__(self, frame: Frame, key: int, bits: FrameBits, queued_ns: int, seq: int) -> None:
        self.frame = frame
        self.key = key
        self.bits = bits
        self.queued_ns = queued_ns
        self.seq = seq
        self.attempts = 0
        #: earliest start allowed by a delay fault; -1 until the fault rules have looked at it
        self.not_before_ns = -1


class AcceptanceFilter:
    def __init__(self, can_id: int, can_mask: int, extended: bool | None = None) -> None:
        self.can_id = can_id
        self.can_mask = can_mask
        self.extended = extended

    def matches(self, arbitration_id: int, is_extended: bool) -> bool:
        if self.extended is not None and self.extended != is_extended:
            return False
        return (arbitration_id ^ self.can_id) & self.can_mask == 0


def acceptance_filters(filters: can.typechecking.CanFilters | None) -> list[AcceptanceFilter]:
    """python-can's filter dicts (`can_id`, `can_mask`, optional `extended`) as the
    controller's filters; none (None or empty) accepts every frame."""
    return [AcceptanceFilter(f["can_id"], f["can_mask"], f.get("extended")) for f in filters or ()]


#: compiled filters: one (mask, extended, frozenset of id & mask) per distinct (mask, extended);
#: `(id ^ can_id) & mask == 0` is `id & mask == can_id & mask`, so one set lookup tests every
#: filter of a group (a CANopen device's filters all share the 11-bit mask)
_FilterGroup = tuple[int, bool | None, frozenset[int]]


def _compile_filters(filters: Sequence[AcceptanceFilter]) -> tuple[_FilterGroup, ...]:
    groups: dict[tuple[int, bool | None], set[int]] = {}
    for f in filters:
        groups.setdefault((f.can_mask, f.extended), set()).add(f.can_id & f.can_mask)
    return tuple((mask, extended, frozenset(ids)) for (mask, extended), ids in groups.items())


def frame_bits_of(frame: Frame) -> FrameBits:
    """The exact bit count of a frame, validating it on the way."""
    if not (
        frame.is_extended_id
        or frame.is_remote_frame
        or frame.is_fd
        or frame.bitrate_switch
        or frame.error_state_indicator
    ) and frame.dlc == len(frame.data):
        return classic_frame_bits(frame.arbitration_id, frame.data)
    return frame_bits(
        frame.arbitration_id,
        frame.data,
        is_extended=frame.is_extended_id,
        is_remote=frame.is_remote_frame,
        dlc=frame.dlc,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
    )


class CanController:
    """One node's CAN controller on a `CanWire`."""

    def __init__(
        self,
        name: str,
        *,
        mailboxes: int = 3,
        tx_queue_len: int = 1024,
        mailbox_order: str = "id",
        loopback: bool = False,
        auto_recovery: bool = True,
        listen_only: bool = False,
    ) -> None:
        if mailboxes < 1:
            raise ValueError(f"controller {name!r}: needs at least one TX mailbox")
        if tx_queue_len < 0:
            raise ValueError(f"controller {name!r}: TX queue length must not be negative")
        if mailbox_order not in MAILBOX_ORDERS:
            raise ValueError(f"controller {name!r}: mailbox order must be one of {MAILBOX_ORDERS}")
        self.name = name
        self.mailbox_count = mailboxes
        self.tx_queue_len = tx_queue_len
        self.mailbox_order = mailbox_order
        self.loopback = loopback
        self.auto_recovery = auto_recovery
        #: bus monitoring: hears every frame, never acknowledges, flags an error or transmits
        self.listen_only = listen_only
        self.counters = ErrorCounters()
        self.connected = True
        self.wire: CanWire | None = None
        self._mailboxes: list[TxRequest] = []
        self._queue: deque[tuple[Frame, int, FrameBits]] = deque()  # frame, queued at, bits
        self._filters: tuple[AcceptanceFilter, ...] = ()
        self._filter_groups: tuple[_FilterGroup, ...] = ()
        self._rx_handlers: list[Callable[[Frame], None]] = []
        self._seq = 0
        self.suspend_until_ns = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_filtered = 0

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> ErrorState:
        return self.counters.state

    @property
    def tec(self) -> int:
        return self.counters.tec

    @property
    def rec(self) -> int:
        return self.counters.rec

    @property
    def pending(self) -> int:
        return len(self._mailboxes) + len(self._queue)

    # -- transmit -----------------------------------------------------------------------------
    def send(self, msg: can.Message | Frame) -> None:
        """Queue a frame for transmission; raises ValueError for a malformed frame (TypeError
        for a Message's field of the wrong type)."""
        if self.listen_only:
            raise ListenOnlyError(f"{self.name}: a listen-only controller does not transmit")
        frame = msg if isinstance(msg, Frame) else frame_of(msg)
        bits = frame_bits_of(frame)  # validates the frame before it is accepted
        now = self.wire.kernel.now_ns if self.wire is not None else 0
        if len(self._mailboxes) < self.mailbox_count:
            self._load_mailbox(frame, now, bits)
        elif len(self._queue) < self.tx_queue_len:
            self._queue.append((frame, now, bits))
        else:
            raise TxQueueFull(f"{self.name}: TX queue full ({self.tx_queue_len} frames)")
        if self.wire is not None:
            self.wire.notify_pending(self)

    def _load_mailbox(self, frame: Frame, queued_ns: int, bits: FrameBits) -> None:
        """Mailboxes are kept in offer order, so the head is always the first one: by id, the
        lowest key first and the older of equal keys first; else the oldest first."""
        self._seq += 1
        key = arbitration_key(frame.arbitration_id, frame.is_extended_id, frame.is_remote_frame)
        mailboxes = self._mailboxes
        index = len(mailboxes)
        if self.mailbox_order == "id":
            while index and mailboxes[index - 1].key > key:
                index -= 1
        mailboxes.insert(index, TxRequest(frame, key, bits, queued_ns, self._seq))

    def head(self) -> TxRequest | None:
        """The frame this controller offers in the next arbitration, if any."""
        if not self._mailboxes or not self.connected or self.counters.bus_off:
            return None
        return self._mailboxes[0]

    def isolated_head(self) -> TxRequest | None:
        """The frame it sends into its own cut-off stub of cable (see `disconnect`)."""
        if not self._mailboxes or self.counters.bus_off:
            return None
        return self._mailboxes[0]

    def flush_tx(self) -> None:
        """Abort every queued frame (python-can's `flush_tx_buffer`)."""
        self._mailboxes.clear()
        self._queue.clear()

    def on_tx_done(self, request: TxRequest) -> None:
        """Called by the wire when `request` completed without error."""
        if request in self._mailboxes:  # a flush_tx during transmission cannot stop the frame
            self._mailboxes.remove(request)
        self.counters.on_tx_success()
        self.frames_sent += 1
        if self._queue:
            self._load_mailbox(*self._queue.popleft())

    def on_tx_error(self, increment: int) -> None:
        self.counters.on_tx_error(increment)

    # -- receive ------------------------------------------------------------------------------
    def set_filters(self, filters: Sequence[AcceptanceFilter]) -> None:
        self._filters = tuple(filters)
        self._filter_groups = _compile_filters(self._filters)

    def add_rx_handler(self, handler: Callable[[Frame], None]) -> None:
        """`handler(frame)` for every frame that passes the filters; the Frame is shared with
        the other receivers, so a handler never changes it (`as_message` makes a Message)."""
        self._rx_handlers.append(handler)

    def accepts(self, arbitration_id: int, is_extended: bool) -> bool:
        if not self._filters:
            return True
        for mask, extended, ids in self._filter_groups:  # noqa: SIM110 - runs for every frame
            if arbitration_id & mask in ids and (extended is None or extended == is_extended):
                return True
        return False

    def deliver(self, frame: Frame) -> None:
        """A frame seen on the wire (or looped back) reaches this controller."""
        if not self.accepts(frame.arbitration_id, frame.is_extended_id):
            self.frames_filtered += 1
            return
        self.receive_accepted(frame)

    def receive_accepted(self, frame: Frame) -> None:
        """Hand a frame that passed the filters to the handlers."""
        self.frames_received += 1
        for handler in self._rx_handlers:
            handler(frame)

    def on_rx_success(self) -> None:
        self.counters.on_rx_success()

    def on_rx_error(self, increment: int) -> None:
        self.counters.on_rx_error(increment)

    # -- faults -------------------------------------------------------------------------------
    def force_bus_off(self) -> None:
        """Fault injection: the node's TEC jumps past 255 (as after a run of TX errors)."""
        self.counters.enter_bus_off()
        if self.wire is not None:
            self.wire.notify_bus_off(self)

    def disconnect(self) -> None:
        """Cut the node off the wire: nobody hears it and it hears nobody until reconnected.
        It keeps sending into its stub of cable, where no node acknowledges (the wire runs
        those attempts: ACK errors up to error-passive)."""
        if not self.connected:
            return
        self.connected = False
        if self.wire is not None:
            self.wire.isolate(self)

    def reconnect(self) -> None:
        """Join the wire again, once the attempt it is making on its stub has ended."""
        if self.wire is not None:
            self.wire.rejoin(self)
        else:
            self.connected = True

    # -- the Faultable interface (`canbench.plant.faultable`) --------------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        """A controller takes bus-off and disconnect (a `channel` option names it: ignored)."""
        if kind not in CONTROLLER_FAULTS:
            raise ValueError(refusal(CONTROLLER_FAULTS, kind))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        self.check_fault(kind)
        if kind == "bus-off":
            self.force_bus_off()
            return "bus-off"
        self.disconnect()
        return "disconnected"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """A cut cable mended; a bus-off ends by itself (after 128 x 11 recessive bits)."""
        if kind != "disconnect":
            raise ValueError(refusal(("disconnect",), kind, "an end to"))
        self.reconnect()
        return "reconnected"
