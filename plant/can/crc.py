"""CAN CRCs: CRC-15 of classic frames, CRC-17 and CRC-21 of CAN FD frames (ISO 11898-1).

All three are plain MSB-first CRCs (no reflection, no final xor) over a bit sequence whose
length need not be a multiple of eight. The sequence is taken as an integer and fed to a
byte-wise table; with a zero initial register, leading zero bits change nothing, so the
integer is left-padded with zeros to whole bytes. A non-zero initial register I of width w
equals xoring I into the first w message bits (result = (I x^n + M x^w) mod G), which keeps
the same padding trick.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from functools import cache
from typing import Final

# Generator polynomials without the x^width term (ISO 11898-1, Bosch CAN 2.0 / CAN FD 1.0).
CRC15_POLY: Final = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
CRC17_POLY: Final = 0x1685B  # x^17 + x^16 + x^14 + x^13 + x^11 + x^6 + x^4 + x^3 + x + 1
CRC21_POLY: Final = 0x102899  # x^21 + x^20 + x^13 + x^11 + x^7 + x^4 + x^3 + 1

# ISO CAN FD initialises the CRC-17/21 register with a 1 in its top bit (the non-ISO
# Bosch CAN FD 1.0 used zero). Classic CRC-15 starts from zero.
CRC17_INIT_ISO: Final = 1 << 16
CRC21_INIT_ISO: Final = 1 << 20


class CrcInputError(ValueError):
    """A CRC was asked for over something that is not a '0'/'1' bit string."""


@cache
def crc_table(poly: int, width: int) -> tuple[int, ...]:
    """Byte-wise table: the register after shifting byte i through it from (i << (width-8))."""
    top = 1 << (width - 1)
    mask = (1 << width) - 1
    rows = []
    for i in range(256):
        reg = i << (width - 8)
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & mask if reg & top else (reg << 1) & mask
        rows.append(reg)
    return tuple(rows)


def crc_of_int(value: int, nbits: int, poly: int, width: int, init: int = 0) -> int:
    """CRC of the nbits-long MSB-first bit sequence held in the integer value."""
    if init:
        if nbits < width:
            return _crc_bitwise(value, nbits, poly, width, init)
        value ^= init << (nbits - width)
    table = crc_table(poly, width)
    shift = width - 8
    mask = (1 << width) - 1
    crc = 0
    for byte in value.to_bytes((nbits + 7) >> 3, "big"):
        crc = ((crc << 8) & mask) ^ table[(crc >> shift) ^ byte]
    return crc


def _crc_bitwise(value: int, nbits: int, poly: int, width: int, init: int) -> int:
    """The shift-register definition, one bit at a time (short inputs only)."""
    top = 1 << (width - 1)
    mask = (1 << width) - 1
    reg = init
    for i in range(nbits - 1, -1, -1):
        bit = (value >> i) & 1
        feedback = bit ^ (1 if reg & top else 0)
        reg = (reg << 1) & mask
        if feedback:
            reg ^= poly
    return reg


def _bits_to_int(bits: str) -> int:
    if bits.strip("01"):
        raise CrcInputError(f"CRC input must be a string of '0'/'1' characters, got {bits!r:.40}")
    return int(bits, 2) if bits else 0


def classic_crc15(bits: str) -> int:
    """CAN CRC-15 (poly 0x4599, init 0) over the unstuffed bits from SOF to the end of data."""
    return crc_of_int(_bits_to_int(bits), len(bits), CRC15_POLY, 15)


def fd_crc17(bits: str) -> int:
    """ISO CAN FD CRC-17 (payloads up to 16 bytes) over the given bits, ISO initial value."""
    return crc_of_int(_bits_to_int(bits), len(bits), CRC17_POLY, 17, CRC17_INIT_ISO)


def fd_crc21(bits: str) -> int:
    """ISO CAN FD CRC-21 (payloads over 16 bytes) over the given bits, ISO initial value."""
    return crc_of_int(_bits_to_int(bits), len(bits), CRC21_POLY, 21, CRC21_INIT_ISO)
