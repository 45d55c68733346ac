"""ISO 11898-1 fault confinement: the transmit and receive error counters of one node.

    error-active   TEC < 128 and REC < 128
    error-passive  TEC >= 128 or REC >= 128
    bus-off        TEC > 255; left after 128 occurrences of 11 consecutive recessive bits

Counter rules modelled (ISO 11898-1 clause 12.1.4, simplified to the cases the wire produces):
a transmitter that detects an error adds 8 to TEC; a receiver adds 1 to REC; a successful
transmission takes 1 from TEC; a successful reception takes 1 from REC, or sets it to 127 when it
was above 127.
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

    @property
    def state(self) -> ErrorState:
        if self.bus_off:
            return ErrorState.BUS_OFF
        if self.tec >= ERROR_PASSIVE_LIMIT or self.rec >= ERROR_PASSIVE_LIMIT:
            return ErrorState.ERROR_PASSIVE
        return ErrorState.ERROR_ACTIVE

    def on_tx_error(self) -> None:
        if self.bus_off:
            return
        self.tec += TX_ERROR_INCREMENT
        if self.tec > BUS_OFF_LIMIT:
            self.enter_bus_off()

    def on_rx_error(self) -> None:
        if not self.bus_off:
            self.rec += RX_ERROR_INCREMENT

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
        self.recovery_sequences_seen = 0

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
