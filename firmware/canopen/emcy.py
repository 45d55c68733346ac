"""The EMCY producer (CiA 301 section 7.2.7): one frame per error that appears or is reset.

Frame (8 bytes, COB-ID 0x080 + node id):

    byte 0-1  emergency error code (u16 LE)
    byte 2    error register 0x1001 after the event
    byte 3-7  manufacturer-specific; this device: byte 3 fault source id, bytes 4-5 a detail
              value (i16 LE, unit per source), bytes 6-7 milliseconds since boot (u16 LE, wraps)

The producer keeps the set of active errors; the error register is the OR of their category
bits plus bit 0 (generic) while any error is active. When the last error goes, it sends the
"error reset / no error" EMCY 0x0000. No EMCY leaves in NMT STOPPED (CiA 301): those are counted.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Final

EMCY_FRAME: Final = struct.Struct("<HBBhH")
NO_ERROR: Final = 0x0000
ERROR_REGISTER_GENERIC: Final = 0x01
ERROR_REGISTER_CURRENT: Final = 0x02
ERROR_REGISTER_VOLTAGE: Final = 0x04
ERROR_REGISTER_TEMPERATURE: Final = 0x08
ERROR_REGISTER_COMMUNICATION: Final = 0x10
ERROR_REGISTER_PROFILE: Final = 0x20
ERROR_REGISTER_MANUFACTURER: Final = 0x80
MS_WRAP: Final = 0x10000


class EmcyProducer:
    def __init__(
        self,
        send: Callable[[bytes], bool],
        now_s: Callable[[], float],
        on_register: Callable[[int, int], None],
    ) -> None:
        """`on_register(error_register, error_code)` mirrors 0x1001 and 0x603F in the OD."""
        self._send = send
        self._now_s = now_s
        self._on_register = on_register
        self.active: dict[int, int] = {}  # error code -> register bits
        self.enabled = True
        self.sent = 0
        self.suppressed = 0
        self.history: list[int] = []

    @property
    def error_register(self) -> int:
        bits = 0
        for category in self.active.values():
            bits |= category
        return bits | ERROR_REGISTER_GENERIC if self.active else 0

    def signal(self, code: int, register_bits: int, source: int = 0, detail: int = 0) -> None:
        """A new error (sent once; signalling an active error again sends nothing)."""
        if code in self.active:
            return
        self.active[code] = register_bits
        self._on_register(self.error_register, code)
        self._emit(code, source, detail)

    def clear(self, code: int) -> None:
        """One error gone; the error reset EMCY 0x0000 when it was the last one."""
        if self.active.pop(code, None) is None:
            return
        if self.active:
            self._on_register(self.error_register, next(reversed(self.active)))
            return
        self._on_register(0, NO_ERROR)
        self._emit(NO_ERROR, 0, 0)

    def clear_all(self) -> None:
        """Every error gone (fault reset): the error reset EMCY."""
        if not self.active:
            return
        self.active.clear()
        self._on_register(0, NO_ERROR)
        self._emit(NO_ERROR, 0, 0)

    def _emit(self, code: int, source: int, detail: int) -> None:
        self.history.append(code)
        if not self.enabled:
            self.suppressed += 1
            return
        ms = int(self._now_s() * 1000.0) % MS_WRAP
        detail = max(-(2**15), min(2**15 - 1, int(detail)))
        payload = EMCY_FRAME.pack(code, self.error_register, source, detail, ms)
        if self._send(payload):
            self.sent += 1
        else:
            self.suppressed += 1
