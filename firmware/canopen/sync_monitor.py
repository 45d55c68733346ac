"""The SYNC consumer's checks (CiA 301 section 7.2.5): the SYNC's length and its period.

- 0x1019 synchronous counter overflow value: above 0, every SYNC carries a 1-byte counter;
  0 (or absent), a SYNC carries no data. A SYNC of another length is not processed: EMCY 0x8240
  (unexpected SYNC data length), reset by the next SYNC of the right length.
- 0x1006 communication cycle period (us): when above 0, a SYNC missing for 1.5 periods raises
  EMCY 0x8100 (communication, generic; the reading CANopenNode takes of the period), reset by
  the next SYNC.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

from canbench.firmware.canopen.emcy import ERROR_REGISTER_COMMUNICATION, EmcyProducer
from canbench.firmware.canopen.object_dictionary import ObjectDictionary

COMMUNICATION_CYCLE_PERIOD: Final = 0x1006
SYNC_COUNTER_OVERFLOW: Final = 0x1019
EMCY_SYNC_LENGTH: Final = 0x8240
EMCY_SYNC_TIMEOUT: Final = 0x8100
US_PER_S: Final = 1e6
TIMEOUT_PERIODS: Final = 1.5


class SyncMonitor:
    def __init__(self, od: ObjectDictionary, emcy: EmcyProducer) -> None:
        self._od = od
        self._emcy = emcy
        self.expected_dlc = 0
        self.timeout_s = 0.0
        self._last_s: float | None = None  # None: no SYNC yet (not monitored)

    def configure(self) -> None:
        """Read 0x1019 and 0x1006 and follow their writes."""
        od = self._od
        if (SYNC_COUNTER_OVERFLOW, 0) in od:
            self._set_overflow(od.get(SYNC_COUNTER_OVERFLOW))
            od.set_hook(SYNC_COUNTER_OVERFLOW, 0, self._set_overflow)
        if (COMMUNICATION_CYCLE_PERIOD, 0) in od:
            self._set_period(od.get(COMMUNICATION_CYCLE_PERIOD))
            od.set_hook(COMMUNICATION_CYCLE_PERIOD, 0, self._set_period)
        self._last_s = None

    def _set_overflow(self, value: int | float) -> None:
        self.expected_dlc = 1 if int(value) > 0 else 0

    def _set_period(self, value: int | float) -> None:
        self.timeout_s = TIMEOUT_PERIODS * int(value) / US_PER_S

    def on_sync(self, dlc: int, now_s: float) -> bool:
        """True if the SYNC is to be processed (its length is right)."""
        if dlc != self.expected_dlc:
            self._emcy.signal(EMCY_SYNC_LENGTH, ERROR_REGISTER_COMMUNICATION, detail=dlc)
            return False
        self._emcy.clear(EMCY_SYNC_LENGTH)
        self._emcy.clear(EMCY_SYNC_TIMEOUT)
        self._last_s = now_s
        return True

    def poll(self, now_s: float) -> None:
        last_s = self._last_s
        if self.timeout_s > 0.0 and last_s is not None and now_s - last_s > self.timeout_s:
            self._emcy.signal(EMCY_SYNC_TIMEOUT, ERROR_REGISTER_COMMUNICATION)
