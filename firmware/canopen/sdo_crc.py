"""The CRC of an SDO block transfer (CiA 301 section 7.2.4.3.16): CRC-16-CCITT, polynomial
x^16 + x^12 + x^5 + 1 (0x1021), initial value 0, no reflection, no final XOR ("XMODEM")."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

POLYNOMIAL: Final = 0x1021
TOP_BIT: Final = 0x8000
MASK_16: Final = 0xFFFF


def _table() -> tuple[int, ...]:
    rows: list[int] = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ POLYNOMIAL) if crc & TOP_BIT else crc << 1
        rows.append(crc & MASK_16)
    return tuple(rows)


_TABLE: Final = _table()


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    """The CRC of `data`, continuing from `crc` (0 to start)."""
    for byte in data:
        crc = ((crc << 8) & MASK_16) ^ _TABLE[(crc >> 8) ^ byte]
    return crc
