"""A node cut off the wire, still sending into its own stub of cable.

A cut cable leaves the node's transceiver on a stretch of cable of its own. It keeps sending
the frame in its first mailbox; no node acknowledges, so every attempt ends in an ACK error
(worked out by `error_signalling`): TEC +8 an attempt, error-passive at the 16th, and no
further, since an error-passive transmitter's ACK error with no dominant bit during its
passive flag does not count. The frame is never counted as sent. Attempts are timed as on the
wire: the frame up to the ACK slot, the error flag and delimiter, the intermission, and the
8-bit suspend transmission once error-passive.

Reconnected, the node joins the wire when the attempt it is making ends (a contact closing
between two attempts; an attempt cut in half by the closing contact is not modelled), and its
first frame there is the stale one it was resending.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import TYPE_CHECKING

from canbench.plant.can.bitstream import INTERMISSION_BITS, SUSPEND_TRANSMISSION_BITS
from canbench.plant.can.controller import CanController, TxRequest
from canbench.plant.can.error_signalling import ErrorSignal, ack_error, layout_of
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.kernel import PRIORITY_WIRE, EventHandle

if TYPE_CHECKING:
    from canbench.plant.can.wire import CanWire


class CableStub:
    """The attempts of one cut-off controller, on the same clock as its wire."""

    def __init__(self, wire: CanWire, controller: CanController) -> None:
        self.wire = wire
        self.controller = controller
        self.attempts = 0
        self._event: EventHandle | None = None
        self._attempt: tuple[TxRequest, ErrorSignal] | None = None
        self._rejoin = False
        self._idle_ns = 0

    def start(self) -> None:
        """Send the first mailbox's frame, at once or after the stub's intermission."""
        if self._event is not None and self._event.pending:
            return
        controller = self.controller
        if controller.connected or controller.isolated_head() is None:
            return
        now = self.wire.kernel.now_ns
        when = max(now, self._idle_ns, controller.suspend_until_ns)
        self._event = self.wire.kernel.call_at(when, self._begin, PRIORITY_WIRE)

    def rejoin(self) -> bool:
        """Called on reconnection: True if the node is mid-attempt and joins when it ends."""
        if self._attempt is not None:
            self._rejoin = True
            return True
        if self._event is not None:
            self._event.cancel()
            self._event = None
        return False

    def stop(self) -> None:
        """The controller left the wire altogether."""
        if self._event is not None:
            self._event.cancel()
            self._event = None
        self._attempt = None

    def _begin(self) -> None:
        self._event = None
        controller = self.controller
        request = controller.isolated_head()
        if controller.connected or request is None:
            return
        request.attempts += 1
        self.attempts += 1
        outcome = ack_error(layout_of(request.frame), controller.state is ErrorState.ERROR_PASSIVE)
        wire = self.wire
        flag_bits_ns = request.bits.first_bits_ns(
            outcome.flag_start, wire.bitrate_bps, wire.data_bitrate_bps
        )
        end_ns = wire.kernel.now_ns + flag_bits_ns + wire.bit_time_ns(outcome.error_frame_bits)
        self._attempt = (request, outcome)
        self._event = wire.kernel.call_at(end_ns, self._end, PRIORITY_WIRE)

    def _end(self) -> None:
        self._event = None
        attempt = self._attempt
        assert attempt is not None  # scheduled by _begin with its attempt
        self._attempt = None
        _, outcome = attempt
        controller = self.controller
        now = self.wire.kernel.now_ns
        tec_delta = outcome.participants[0].tec_delta
        if tec_delta:
            controller.on_tx_error(tec_delta)
        controller.counters.note_state(now)
        self._idle_ns = now + self.wire.bit_time_ns(INTERMISSION_BITS)
        if controller.state is ErrorState.ERROR_PASSIVE:
            controller.suspend_until_ns = self._idle_ns + self.wire.bit_time_ns(
                SUSPEND_TRANSMISSION_BITS
            )
        if self._rejoin:
            self._rejoin = False
            controller.connected = True
            self.wire.notify_pending(controller)
            return
        self.start()
