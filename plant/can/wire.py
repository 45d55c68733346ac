"""The CAN wire: one shared medium with bit timing, arbitration, error frames and bus-off.

The wire is event driven, with two events per frame:

    idle   -> arbitrate: every connected controller with a pending frame offers its head frame;
              the lowest arbitration key wins; the frame occupies the bus for its exact bit count
    EOF    -> the frame is delivered to every other connected controller (through its filters)
              and to taps (loggers, statistics); 3 bits of intermission later the bus is idle

A frame needs an acknowledgement: at least one other connected node in normal mode (not
listen-only, not bus-off), or a tap that acknowledges (a recorder, a replay's observer, as a
normal-mode interface would). A frame nobody acknowledges, and a corrupted frame, end early in
an error frame worked out bit by bit (`error_signalling.py`: superposed flags, passive flags,
delimiter, the counters' rules); the frame stays pending, and is sent again after the 3-bit
intermission, 8 bits later still if its sender is error-passive (suspend transmission). A node
cut off the wire keeps sending into its own stub of cable (`stub.py`). Frames queued at the
same instant arbitrate together, because an arbitration is always scheduled as an event rather
than run inside `send`.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from typing import Final

import can

from canbench.plant.can.arbitration import wins
from canbench.plant.can.bitstream import INTERMISSION_BITS, SUSPEND_TRANSMISSION_BITS
from canbench.plant.can.controller import CanController, TxRequest
from canbench.plant.can.error_signalling import (
    DETECTED_ACK,
    DETECTED_BIT,
    DETECTED_FORM,
    ErrorSignal,
    Participant,
    ack_error,
    layout_of,
    signal,
)
from canbench.plant.can.fault_confinement import (
    RECOVERY_SEQUENCE_BITS,
    RECOVERY_SEQUENCES,
    ErrorState,
)
from canbench.plant.can.faults import WireFaults
from canbench.plant.can.message import Frame, as_message, received
from canbench.plant.can.stub import CableStub
from canbench.plant.kernel import NS_PER_S, PRIORITY_WIRE, EventHandle, Kernel

#: SocketCAN error-frame class bits (linux/can/error.h) used for the error frames the wire logs.
CAN_ERR_PROT: Final = 0x00000008
CAN_ERR_ACK: Final = 0x00000020  # no acknowledgement of a transmission
CAN_ERR_BUSOFF: Final = 0x00000040
CAN_ERR_CNT: Final = 0x00000200  # data[6], data[7] hold the TX and RX error counters
CAN_ERR_PROT_BIT: Final = 0x01  # data[2]: the transmitter saw a bit error
CAN_ERR_PROT_FORM_OR_BIT: Final = 0x02  # data[2]: "bit stuffing / form error" family
CAN_ERR_PROT_TX: Final = 0x80  # data[2]: the error was seen while transmitting
CAN_ERR_PROT_LOC_ACK: Final = 0x19  # data[3]: in the ACK slot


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
        #: error frames only: when the first error flag started, the superposed flags'
        #: dominant bits and the error frame's bits (flags and delimiter)
        self.flag_ns = end_ns
        self.flag_dominant_bits = 0
        self.error_frame_bits = 0

    @property
    def log_ns(self) -> int:
        """When a controller reports it: a frame at its end of frame, an error at its flag."""
        return self.end_ns if self.kind is WireEventKind.FRAME else self.flag_ns

    @property
    def msg(self) -> can.Message:
        msg = self._msg
        if msg is None:
            frame = self.frame
            assert frame is not None  # only an error event has no frame, and it has its msg
            msg = self._msg = as_message(frame)
        return msg


def apply_error_counters(controller: CanController, outcome: Participant, now_ns: int) -> None:
    """What one error frame did to a node's counters (worked out by the signalling)."""
    if outcome.tec_delta:
        controller.on_tx_error(outcome.tec_delta)
    if outcome.rec_delta:
        controller.on_rx_error(outcome.rec_delta)
    controller.counters.note_state(now_ns)


def error_message(detected: int, sender: CanController, flag_ns: int, channel: str) -> can.Message:
    """The error frame as SocketCAN reports it: its class, and the sender's TEC and REC."""
    data = bytearray(8)
    if detected == DETECTED_ACK:
        can_id = CAN_ERR_ACK | CAN_ERR_CNT
        data[3] = CAN_ERR_PROT_LOC_ACK
    else:
        can_id = CAN_ERR_PROT | CAN_ERR_CNT
        kind = CAN_ERR_PROT_BIT if detected == DETECTED_BIT else CAN_ERR_PROT_FORM_OR_BIT
        data[2] = kind | CAN_ERR_PROT_TX if detected in (DETECTED_BIT, DETECTED_FORM) else kind
    counters = sender.counters
    data[6] = min(counters.tec, 255)
    data[7] = min(counters.rec, 255)
    return can.Message(
        timestamp=flag_ns / NS_PER_S,
        arbitration_id=can_id,
        is_error_frame=True,
        is_extended_id=False,
        dlc=8,
        data=bytes(data),
        channel=channel,
    )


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
        self._acknowledging_taps: list[Callable[[WireEvent], None]] = []
        self._stubs: dict[str, CableStub] = {}
        #: the bus is busy (a frame, an error frame or intermission) until this instant
        self._busy_until_ns = 0
        self._intermission_ns = self.bit_time_ns(INTERMISSION_BITS)
        #: the pending arbitration's raw kernel entry (never cancelled, so no handle is needed)
        # one event object each, re-armed, not one per frame
        self._arbitration = self.kernel.timer(self._arbitrate, PRIORITY_WIRE)
        self._end_of_frame = self.kernel.timer(self._end_frame, PRIORITY_WIRE)
        #: the frame on the bus until its end of frame: sender, request, start, drop verdict
        self._in_flight: tuple[CanController, TxRequest, int, frozenset[str] | None] | None = None
        #: receivers whose error flags went unseen (passive flags) on the frame in flight
        self._flagged: list[tuple[CanController, Participant]] | None = None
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
        stub = self._stubs.pop(controller.name, None)
        if stub is not None:
            stub.stop()

    def add_tap(self, tap: Callable[[WireEvent], None], *, acknowledge: bool = False) -> None:
        """Observe every frame and error frame (loggers, statistics, bridges). A tap that
        `acknowledge`s stands for a normal-mode interface on the wire: while it is attached,
        every frame is acknowledged."""
        self._taps.append(tap)
        if acknowledge:
            self._acknowledging_taps.append(tap)

    def remove_tap(self, tap: Callable[[WireEvent], None]) -> None:
        self._taps.remove(tap)
        if tap in self._acknowledging_taps:
            self._acknowledging_taps.remove(tap)

    def _acknowledged(self, sender: CanController) -> bool:
        """Some node other than the sender acknowledges: connected, normal mode, not bus-off."""
        if self._acknowledging_taps:
            return True
        for controller in self.controllers:  # noqa: SIM110 - runs for every frame
            if (
                controller is not sender
                and controller.connected
                and not controller.listen_only
                and not controller.counters.bus_off
            ):
                return True
        return False

    # -- a cut cable --------------------------------------------------------------------------
    def isolate(self, controller: CanController) -> None:
        """`controller` is cut off: its attempts run on a stub of cable of its own."""
        stub = self._stubs.get(controller.name)
        if stub is None:
            stub = self._stubs[controller.name] = CableStub(self, controller)
        stub.start()

    def rejoin(self, controller: CanController) -> None:
        stub = self._stubs.get(controller.name)
        if stub is None or not stub.rejoin():
            controller.connected = True
            self.notify_pending(controller)

    def bit_time_ns(self, bits: int) -> int:
        """Duration of `bits` nominal bits, rounded up to whole nanoseconds."""
        return -(-bits * NS_PER_S // self.bitrate_bps)

    @property
    def busy(self) -> bool:
        return self.kernel.now_ns < self._busy_until_ns

    # -- arbitration --------------------------------------------------------------------------
    def notify_pending(self, controller: CanController) -> None:
        """A controller has a frame ready; arbitrate at the next idle instant."""
        if not controller.connected:
            self.isolate(controller)
            return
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
        corrupt_at_bit = verdict.corrupt_at_bit
        if corrupt_at_bit is not None and self._corrupt(
            sender, request, start_ns, corrupt_at_bit - 1, verdict.seen_by
        ):
            return
        if not self._acknowledged(sender):
            outcome = ack_error(layout_of(request.frame), sender.state is ErrorState.ERROR_PASSIVE)
            self._start_error(sender, request, start_ns, outcome, [])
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
        sender_counters = sender.counters
        if sender_counters.tec:  # a success only ever changes a non-zero TEC
            sender.on_tx_done(request)
            sender_counters.note_state(now)
        else:
            sender.on_tx_done(request)
        arbitration_id = frame.arbitration_id
        is_extended = frame.is_extended_id
        rx = received(frame, timestamp, self.name, True)  # one for every receiver and tap
        flagged = self._flagged
        if flagged is not None:
            self._flagged = None
            for controller, outcome in flagged:
                apply_error_counters(controller, outcome, now)
        for controller in self.controllers:
            if controller is sender or not controller.connected:
                continue
            counters = controller.counters
            if counters.bus_off:
                if controller.auto_recovery:
                    self._recover_if_done(controller, 1)
                continue
            if flagged is not None and any(c is controller for c, _ in flagged):
                continue  # it signalled an error: no frame for it, no successful reception
            if counters.rec:  # a successful reception only ever changes a non-zero REC
                counters.on_rx_success()
                counters.note_state(now)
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

    # -- error frames -------------------------------------------------------------------------
    def _corrupt(
        self,
        sender: CanController,
        request: TxRequest,
        start_ns: int,
        bit: int,
        seen_by: frozenset[str] | None,
    ) -> bool:
        """A disturbance inverts bit `bit` for every node (`seen_by` None) or those named.
        True if an error frame follows; False if the frame goes through (nobody saw it, or
        only error-passive receivers, whose passive flags nobody else sees)."""
        receivers = [
            c
            for c in self.controllers
            if c is not sender and c.connected and not c.listen_only and not c.counters.bus_off
        ]
        participants = [Participant(sender.state is ErrorState.ERROR_PASSIVE, seen_by is None)]
        for controller in receivers:
            disturbed = seen_by is None or controller.name in seen_by
            participants.append(
                Participant(controller.state is ErrorState.ERROR_PASSIVE, disturbed)
            )
        outcome = signal(layout_of(request.frame), participants, bit, bit)
        if outcome is None:  # no node saw the disturbance
            return False
        if participants[0].flag_start < 0:
            # only error-passive receivers flagged, unseen: the frame is valid but for them
            pairs = zip(receivers, participants[1:], strict=True)
            self._flagged = [(c, p) for c, p in pairs if p.flag_start >= 0]
            return False
        self._start_error(sender, request, start_ns, outcome, receivers)
        return True

    def _start_error(
        self,
        sender: CanController,
        request: TxRequest,
        start_ns: int,
        outcome: ErrorSignal,
        receivers: list[CanController],
    ) -> None:
        """The bus carries the frame up to the first error flag, then the error frame at the
        nominal bitrate, then the intermission."""
        flag_ns = start_ns + request.bits.first_bits_ns(
            outcome.flag_start, self.bitrate_bps, self.data_bitrate_bps
        )
        end_ns = flag_ns + self.bit_time_ns(outcome.error_frame_bits)
        self._busy_until_ns = end_ns + self._intermission_ns
        self.kernel.call_at(
            end_ns,
            lambda: self._end_error(sender, request, start_ns, flag_ns, outcome, receivers),
            PRIORITY_WIRE,
        )

    def _end_error(
        self,
        sender: CanController,
        request: TxRequest,
        start_ns: int,
        flag_ns: int,
        outcome: ErrorSignal,
        receivers: list[CanController],
    ) -> None:
        now = self.kernel.now_ns
        participants = outcome.participants
        apply_error_counters(sender, participants[0], now)
        for controller, participant in zip(receivers, participants[1:], strict=True):
            apply_error_counters(controller, participant, now)
        self.error_frames += 1
        if sender.counters.bus_off:
            self.notify_bus_off(sender)
        if self._taps:
            event = WireEvent(
                WireEventKind.ERROR,
                None,
                sender.name,
                start_ns,
                now,
                outcome.end,
                request.queued_ns,
                error_message(outcome.detected, sender, flag_ns, self.name),
            )
            event.flag_ns = flag_ns
            event.flag_dominant_bits = outcome.dominant_bits
            event.error_frame_bits = outcome.error_frame_bits
            for tap in tuple(self._taps):
                tap(event)
        recessive_ns = self._bit_instant_ns(request, start_ns, flag_ns, outcome)
        self._finish(sender, now + self._intermission_ns, min(recessive_ns, now))

    def _bit_instant_ns(
        self, request: TxRequest, start_ns: int, flag_ns: int, outcome: ErrorSignal
    ) -> int:
        """When the recessive run that ends the error frame began (frame bits before the
        first flag at their rates, flag and delimiter bits at the nominal rate)."""
        bit = outcome.recessive_from
        if bit >= outcome.flag_start:
            return flag_ns + self.bit_time_ns(bit - outcome.flag_start)
        return start_ns + request.bits.first_bits_ns(bit, self.bitrate_bps, self.data_bitrate_bps)

    def _finish(self, sender: CanController, idle_ns: int, recessive_since_ns: int = -1) -> None:
        """Release the bus at `idle_ns`; an error-passive sender suspends transmission.
        `recessive_since_ns`: the bus has been recessive since then (an error frame's end),
        which bus-off nodes count toward their recovery; else since `idle_ns`.

        No event marks the bus going idle: `busy` compares the clock with `_busy_until_ns`,
        and any frame still pending already has its arbitration scheduled at that instant.
        """
        if sender.counters.state is ErrorState.ERROR_PASSIVE:
            sender.suspend_until_ns = idle_ns + self.bit_time_ns(SUSPEND_TRANSMISSION_BITS)
        if sender.pending and not self._arbitration.armed:
            self._arbitration.arm_at(idle_ns)  # a retransmission after an error frame
        self._idle_since_ns = idle_ns if recessive_since_ns < 0 else recessive_since_ns
        if self._bus_off:
            self._schedule_recovery()

    # -- bus-off recovery ---------------------------------------------------------------------
    def notify_bus_off(self, controller: CanController) -> None:
        controller.counters.note_state(self.kernel.now_ns)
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
            controller.counters.note_state(self.kernel.now_ns)
            self._bus_off.remove(controller)
            if controller.pending:
                self.notify_pending(controller)

    def recover(self, controller: CanController) -> None:
        """Manual bus-off recovery for controllers without `auto_recovery` (after 128 x 11)."""
        controller.auto_recovery = True
        self._schedule_recovery()
