"""ISO 11898-1 fault confinement: the transmit and receive error counters of one node.

    error-active   TEC < 128 and REC < 128
    error-passive  TEC >= 128 or REC >= 128
    bus-off        TEC > 255; left after 128 occurrences of 11 consecutive recessive bits

Counter rules (the fault confinement rules of CAN 2.0 section 8, which ISO 11898-1 took over):
the error signalling (`error_signalling.py`) works out how much an error frame adds to each
node's TEC and REC (+8 for a transmitter's error flag, +1 for a receiver's, +8 for a receiver
that sees a dominant bit right after its flag); a successful transmission takes 1 from TEC; a
successful reception takes 1 from REC, or sets it to 127 when it was above 127.

The counters also keep, for the summary, their peaks and the virtual time spent error-passive
and bus-off: the wire calls `note_state(now_ns)` wherever a counter may have crossed a limit.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from enum import Enum
from typing import Final

ERROR_PASSIVE_LIMIT: Final = 128
BUS_OFF_LIMIT: Final = 255
RECOVERY_SEQUENCES: Final = 128
RECOVERY_SEQUENCE_BITS: Final = 11
TX_ERROR_INCREMENT: Final = 8
RX_ERROR_INCREMENT: Final = 1
REC_AFTER_PASSIVE_SUCCESS: Final = 127


class ErrorState(Enum):
    ERROR_ACTIVE = "error-active"
    ERROR_PASSIVE = "error-passive"
    BUS_OFF = "bus-off"


class ErrorCounters:
    """TEC, REC and the state they imply; the wire reports events, this class keeps score."""

    def __init__(self) -> None:
        self.tec = 0
        self.rec = 0
        self.bus_off = False  # a field, not a property: the wire reads it per node per frame
        self.recovery_sequences_seen = 0
        self.peak_tec = 0
        self.peak_rec = 0
        self.passive_ns = 0  # completed stretches of time error-passive / bus-off
        self.bus_off_ns = 0
        self._passive_since_ns = -1  # -1: not in that state now
        self._bus_off_since_ns = -1

    @property
    def state(self) -> ErrorState:
        if self.bus_off:
            return ErrorState.BUS_OFF
        if self.tec >= ERROR_PASSIVE_LIMIT or self.rec >= ERROR_PASSIVE_LIMIT:
            return ErrorState.ERROR_PASSIVE
        return ErrorState.ERROR_ACTIVE

    def on_tx_error(self, increment: int = TX_ERROR_INCREMENT) -> None:
        if self.bus_off:
            return
        self.tec += increment
        if self.tec > BUS_OFF_LIMIT:
            self.enter_bus_off()
        self.peak_tec = max(self.peak_tec, self.tec)

    def on_rx_error(self, increment: int = RX_ERROR_INCREMENT) -> None:
        if not self.bus_off:
            self.rec += increment
            self.peak_rec = max(self.peak_rec, self.rec)

    def on_tx_success(self) -> None:
        if self.tec > 0:
            self.tec -= 1

    def on_rx_success(self) -> None:
        if self.rec > ERROR_PASSIVE_LIMIT - 1:
            self.rec = REC_AFTER_PASSIVE_SUCCESS
        elif self.rec > 0:
            self.rec -= 1

    def enter_bus_off(self) -> None:
        self.bus_off = True
        self.tec = BUS_OFF_LIMIT + 1
        self.peak_tec = max(self.peak_tec, self.tec)
        self.recovery_sequences_seen = 0

    def note_state(self, now_ns: int) -> None:
        """Close or open the error-passive and bus-off stretches at `now_ns`."""
        state = self.state
        passive = state is ErrorState.ERROR_PASSIVE
        if passive and self._passive_since_ns < 0:
            self._passive_since_ns = now_ns
        elif not passive and self._passive_since_ns >= 0:
            self.passive_ns += now_ns - self._passive_since_ns
            self._passive_since_ns = -1
        bus_off = state is ErrorState.BUS_OFF
        if bus_off and self._bus_off_since_ns < 0:
            self._bus_off_since_ns = now_ns
        elif not bus_off and self._bus_off_since_ns >= 0:
            self.bus_off_ns += now_ns - self._bus_off_since_ns
            self._bus_off_since_ns = -1

    def time_in_states_ns(self, now_ns: int) -> tuple[int, int]:
        """(time error-passive, time bus-off) up to `now_ns`, a stretch still open included."""
        passive, bus_off = self.passive_ns, self.bus_off_ns
        if self._passive_since_ns >= 0:
            passive += now_ns - self._passive_since_ns
        if self._bus_off_since_ns >= 0:
            bus_off += now_ns - self._bus_off_since_ns
        return passive, bus_off

    def count_recovery_sequences(self, sequences: int) -> bool:
        """Count 11-recessive-bit sequences while bus-off; True once recovery completes."""
        if not self.bus_off:
            return False
        self.recovery_sequences_seen += sequences
        if self.recovery_sequences_seen >= RECOVERY_SEQUENCES:
            self.bus_off = False
            self.tec = 0
            self.rec = 0
            self.recovery_sequences_seen = 0
            return True
        return False
