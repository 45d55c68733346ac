"""The CAN wire: one shared medium with bit timing, arbitration, error frames and bus-off.

The wire is event driven, with two events per frame:

    idle   -> arbitrate: every connected controller with a pending frame offers its head frame;
              the lowest arbitration key wins; the frame occupies the bus for its exact bit count
    EOF    -> the frame is delivered to every other connected controller (through its filters)
              and to taps (loggers, statistics); 3 bits of intermission later the bus is idle

A corrupted frame ends early in an error frame, raises the error counters, and stays pending
for automatic retransmission. Frames queued at the same instant arbitrate together, because an
arbitration is always scheduled as an event rather than run inside `send`.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from typing import Final

import can

from canbench.plant.can.arbitration import wins
from canbench.plant.can.bitstream import ERROR_FRAME_BITS, INTERMISSION_BITS
from canbench.plant.can.controller import CanController, TxRequest
from canbench.plant.can.fault_confinement import (
    RECOVERY_SEQUENCE_BITS,
    RECOVERY_SEQUENCES,
    ErrorState,
)
from canbench.plant.can.faults import WireFaults
from canbench.plant.can.message import Frame, as_message, received
from canbench.plant.kernel import NS_PER_S, PRIORITY_WIRE, EventHandle, Kernel

#: SocketCAN error-frame class bits (linux/can/error.h) used for the error frames the wire logs.
CAN_ERR_PROT: Final = 0x00000008
CAN_ERR_BUSOFF: Final = 0x00000040
CAN_ERR_PROT_FORM_OR_BIT: Final = 0x02  # data[2]: "bit stuffing / form error" family
ERROR_PASSIVE_SUSPEND_BITS: Final = 8


class WireEventKind(Enum):
    FRAME = "frame"
    ERROR = "error"


class WireEvent:
    """What a tap sees: a completed frame or an error frame, with its timing.

    `frame` is a completed frame as its receivers got it (None for an error frame); `msg` is
    it as python-can receives it, built the first time a tap asks (shared by every tap), so a
    tap that only counts frames, as the bus statistics do, costs no Message per frame.
    """

    def __init__(
        self,
        kind: WireEventKind,
        frame: Frame | None,
        sender: str,
        start_ns: int,
        end_ns: int,
        bits: int,
        queued_ns: int,
        error: can.Message | None = None,
    ) -> None:
        self.kind = kind
        self.frame = frame
        self.sender = sender
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.bits = bits
        self.queued_ns = queued_ns
        self._msg = error

    @property
    def msg(self) -> can.Message:
        msg = self._msg
        if msg is None:
            frame = self.frame
            assert frame is not None  # only an error event has no frame, and it has its msg
            msg = self._msg = as_message(frame)
        return msg


class CanWire:
    """A simulated CAN bus segment with nodes attached through `CanController`s."""

    def __init__(
        self,
        kernel: Kernel,
        *,
        name: str = "can0",
        bitrate_bps: int = 500_000,
        data_bitrate_bps: int | None = None,
    ) -> None:
        if bitrate_bps <= 0 or bitrate_bps > 1_000_000:
            raise ValueError(f"wire {name!r}: classic CAN bitrate must be 1..1000000 bit/s")
        if data_bitrate_bps is not None and not 0 < data_bitrate_bps <= 16_000_000:
            raise ValueError(f"wire {name!r}: CAN FD data bitrate must be 1..16000000 bit/s")
        self.kernel = kernel
        self.name = name
        self.bitrate_bps = bitrate_bps
        self.data_bitrate_bps = data_bitrate_bps or bitrate_bps
        self.faults = WireFaults(kernel.rng(f"wire-faults:{name}"))
        self.controllers: list[CanController] = []
        self._taps: list[Callable[[WireEvent], None]] = []
        #: the bus is busy (a frame, an error frame or intermission) until this instant
        self._busy_until_ns = 0
        self._intermission_ns = self.bit_time_ns(INTERMISSION_BITS)
        #: the pending arbitration's raw kernel entry (never cancelled, so no handle is needed)
        # one event object each, re-armed, not one per frame
        self._arbitration = self.kernel.timer(self._arbitrate, PRIORITY_WIRE)
        self._end_of_frame = self.kernel.timer(self._end_frame, PRIORITY_WIRE)
        #: the frame on the bus until its end of frame: sender, request, start, drop verdict
        self._in_flight: tuple[CanController, TxRequest, int, frozenset[str] | None] | None = None
        self._idle_since_ns = 0
        self._recovery: EventHandle | None = None
        self._bus_off: list[CanController] = []
        self.frames = 0
        self.error_frames = 0

    # -- topology -----------------------------------------------------------------------------
    def attach(self, controller: CanController) -> CanController:
        if controller.wire is not None:
            raise ValueError(f"controller {controller.name!r} is already on wire {self.name!r}")
        if any(c.name == controller.name for c in self.controllers):
            raise ValueError(f"wire {self.name!r} already has a node named {controller.name!r}")
        controller.wire = self
        self.controllers.append(controller)
        if controller.pending:
            self.notify_pending(controller)
        return controller

    def detach(self, controller: CanController) -> None:
        if controller in self.controllers:
            self.controllers.remove(controller)
            controller.wire = None
        if controller in self._bus_off:
            self._bus_off.remove(controller)

    def add_tap(self, tap: Callable[[WireEvent], None]) -> None:
        """Observe every frame and error frame (loggers, statistics, bridges)."""
        self._taps.append(tap)

    def remove_tap(self, tap: Callable[[WireEvent], None]) -> None:
        self._taps.remove(tap)

    def bit_time_ns(self, bits: int) -> int:
        """Duration of `bits` nominal bits, rounded up to whole nanoseconds."""
        return -(-bits * NS_PER_S // self.bitrate_bps)

    @property
    def busy(self) -> bool:
        return self.kernel.now_ns < self._busy_until_ns

    # -- arbitration --------------------------------------------------------------------------
    def notify_pending(self, controller: CanController) -> None:
        """A controller has a frame ready; arbitrate at the next idle instant."""
        if not self._arbitration.armed:
            now, busy_until = self.kernel.now_ns, self._busy_until_ns
            self._arbitration.arm_at(now if now > busy_until else busy_until)

    def _arbitrate(self) -> None:
        now = self.kernel.now_ns
        if now < self._busy_until_ns:  # a frame started since this was scheduled
            self._arbitration.arm_at(self._busy_until_ns)
            return
        sender: CanController | None = None
        best: TxRequest | None = None
        contenders = 0
        wake_ns: int | None = None
        faults = self.faults
        delays = faults.has_delays
        for controller in self.controllers:  # in attachment order
            request = controller.head()
            if request is None:
                continue
            ready_ns = controller.suspend_until_ns
            if delays:
                ready_ns = max(ready_ns, faults.release_ns(request, controller.name, now))
            if ready_ns > now:
                wake_ns = ready_ns if wake_ns is None else min(wake_ns, ready_ns)
                continue
            contenders += 1
            if wins(request, best):
                sender, best = controller, request
        if sender is None or best is None:
            if wake_ns is not None:
                self._arbitration.arm_at(wake_ns)
            return
        self._count_idle_recovery(now)
        self._transmit(sender, best, now)
        if contenders > 1 or sender.pending > 1 or wake_ns is not None:
            self._arbitration.arm_at(self._busy_until_ns)  # the losers try again at the next idle

    def _transmit(self, sender: CanController, request: TxRequest, start_ns: int) -> None:
        request.attempts += 1
        verdict = self.faults.judge(request, sender.name, start_ns)
        if verdict.corrupt_at_bit is not None:
            error_bits = verdict.corrupt_at_bit + ERROR_FRAME_BITS
            end_ns = start_ns + self.bit_time_ns(error_bits)
            self._busy_until_ns = end_ns
            self.kernel.call_at(
                end_ns,
                lambda: self._end_error(sender, request, start_ns, error_bits),
                PRIORITY_WIRE,
            )
            return
        on_wire_ns = request.bits.duration_ns(self.bitrate_bps, self.data_bitrate_bps)
        self._busy_until_ns = start_ns + on_wire_ns
        eof_ns = self._busy_until_ns - self._intermission_ns
        # one frame occupies the bus at a time: the wire holds it, not a closure per frame
        self._in_flight = (sender, request, start_ns, verdict.drop_for)
        self._end_of_frame.arm_at(eof_ns)

    # -- completion ---------------------------------------------------------------------------
    def _end_frame(self) -> None:
        in_flight = self._in_flight
        assert in_flight is not None  # this event is scheduled only with a frame on the bus
        sender, request, start_ns, drop_for = in_flight
        self._in_flight = None
        now = self.kernel.now_ns
        frame = request.frame
        timestamp = now / NS_PER_S
        sender.on_tx_done(request)
        arbitration_id = frame.arbitration_id
        is_extended = frame.is_extended_id
        rx = received(frame, timestamp, self.name, True)  # one for every receiver and tap
        for controller in self.controllers:
            if controller is sender or not controller.connected:
                continue
            counters = controller.counters
            if counters.bus_off:
                if controller.auto_recovery:
                    self._recover_if_done(controller, 1)
                continue
            if counters.rec:  # a successful reception only ever changes a non-zero REC
                counters.on_rx_success()
            if drop_for is not None and (not drop_for or controller.name in drop_for):
                continue
            if controller.accepts(arbitration_id, is_extended):
                controller.receive_accepted(rx)
            else:
                controller.frames_filtered += 1
        if sender.loopback:
            sender.deliver(received(frame, timestamp, self.name, False))
        self.frames += 1
        if self._taps:
            event = WireEvent(
                WireEventKind.FRAME,
                rx,
                sender.name,
                start_ns,
                now,
                request.bits.total_bits,
                request.queued_ns,
            )
            for tap in tuple(self._taps):
                tap(event)
        self._finish(sender, self._busy_until_ns)

    def _end_error(
        self, sender: CanController, request: TxRequest, start_ns: int, error_bits: int
    ) -> None:
        now = self.kernel.now_ns
        sender.on_tx_error()
        for controller in self.controllers:
            if controller is not sender and controller.connected:
                controller.on_rx_error()
        self.error_frames += 1
        if sender.counters.bus_off:
            self.notify_bus_off(sender)
        if self._taps:
            error = can.Message(
                timestamp=now / NS_PER_S,
                arbitration_id=CAN_ERR_PROT,
                is_error_frame=True,
                is_extended_id=False,
                dlc=8,
                data=bytes([0, 0, CAN_ERR_PROT_FORM_OR_BIT, 0, 0, 0, 0, 0]),
                channel=self.name,
            )
            event = WireEvent(
                WireEventKind.ERROR,
                None,
                sender.name,
                start_ns,
                now,
                error_bits,
                request.queued_ns,
                error,
            )
            for tap in tuple(self._taps):
                tap(event)
        self._finish(sender, now)

    def _finish(self, sender: CanController, idle_ns: int) -> None:
        """Release the bus at `idle_ns`; an error-passive sender suspends transmission.

        No event marks the bus going idle: `busy` compares the clock with `_busy_until_ns`,
        and any frame still pending already has its arbitration scheduled at that instant.
        """
        if sender.counters.state is ErrorState.ERROR_PASSIVE:
            sender.suspend_until_ns = idle_ns + self.bit_time_ns(ERROR_PASSIVE_SUSPEND_BITS)
        if sender.pending and not self._arbitration.armed:
            self._arbitration.arm_at(idle_ns)  # a retransmission after an error frame
        self._idle_since_ns = idle_ns
        if self._bus_off:
            self._schedule_recovery()

    # -- bus-off recovery ---------------------------------------------------------------------
    def notify_bus_off(self, controller: CanController) -> None:
        if not self.busy and controller not in self._bus_off:
            # its recovery counts idle bits from now, not the idle time before it went bus-off
            self._count_idle_recovery(self.kernel.now_ns)
        if controller not in self._bus_off:
            self._bus_off.append(controller)
        if not self.busy:
            self._schedule_recovery()

    def _count_idle_recovery(self, now_ns: int) -> None:
        """Credit bus-off nodes with the 11-recessive-bit sequences of the idle time just ended."""
        if not self._bus_off:
            self._idle_since_ns = now_ns
            return
        if self._recovery is not None:
            self._recovery.cancel()
            self._recovery = None
        idle_bits = (now_ns - self._idle_since_ns) * self.bitrate_bps // NS_PER_S
        sequences = idle_bits // RECOVERY_SEQUENCE_BITS
        if sequences:
            for controller in tuple(self._bus_off):
                if controller.auto_recovery:
                    self._recover_if_done(controller, sequences)
        self._idle_since_ns = now_ns

    def _schedule_recovery(self) -> None:
        """While idle, schedule the instant the first bus-off node completes recovery."""
        if not self._bus_off:
            return
        waiting = [c for c in self._bus_off if c.auto_recovery]
        if not waiting:
            return
        needed = min(RECOVERY_SEQUENCES - c.counters.recovery_sequences_seen for c in waiting)
        when = self._idle_since_ns + self.bit_time_ns(needed * RECOVERY_SEQUENCE_BITS)
        if self._recovery is not None:
            self._recovery.cancel()
        self._recovery = self.kernel.call_at(
            max(when, self.kernel.now_ns), self._on_idle_recovery, PRIORITY_WIRE
        )

    def _on_idle_recovery(self) -> None:
        self._recovery = None
        if not self.busy:
            self._count_idle_recovery(self.kernel.now_ns)
            self._schedule_recovery()

    def _recover_if_done(self, controller: CanController, sequences: int) -> None:
        if controller.counters.count_recovery_sequences(sequences):
            self._bus_off.remove(controller)
            if controller.pending:
                self.notify_pending(controller)

    def recover(self, controller: CanController) -> None:
        """Manual bus-off recovery for controllers without `auto_recovery` (after 128 x 11)."""
        controller.auto_recovery = True
        self._schedule_recovery()
