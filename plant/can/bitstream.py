"""Exact bit length of a CAN frame on the wire, from its real bitstream (ISO 11898-1).

The frame is built as its unstuffed bit sequence (a Python int, CRC included) and the
dynamic stuff bits are counted on it by the stuffing state machine run a byte at a time
from a table, so the length is exact for the given id and data, not an average. Dominant =
'0', recessive = '1'. `frame_bitstream` gives the stuffed wire string itself (slow).

Classic frame, stuffed region (SOF to the end of the CRC sequence):
    base:     SOF ID(11) RTR IDE r0 DLC(4) DATA(8n) CRC(15)
    extended: SOF ID-A(11) SRR IDE ID-B(18) RTR r1 r0 DLC(4) DATA(8n) CRC(15)
then, unstuffed: CRC delimiter, ACK slot (dominant as seen on the bus), ACK delimiter,
EOF(7) and intermission(3). Remote frames carry a DLC but no data.

CAN FD frame (ISO CAN FD):
    base:     SOF ID(11) RRS IDE FDF res BRS ESI DLC(4) DATA(8n)
    extended: SOF ID-A(11) SRR IDE ID-B(18) RRS FDF res BRS ESI DLC(4) DATA(8n)
dynamically stuffed; then the CRC field with fixed stuff bits: a fixed stuff bit, the stuff
count (3-bit Gray code of the dynamic stuff bits mod 8 plus even parity), a fixed stuff bit,
and the CRC-17 (up to 16 bytes) or CRC-21 (more) with a fixed stuff bit after every 4 CRC
bits: 4 + 17 + 6 = 27 or 4 + 21 + 7 = 32 bits, then CRC delimiter, ACK, EOF, intermission.
Length does not depend on the FD CRC value, so `frame_bits` never computes it.

Modelling choices:
- A stuff bit due after the last CRC bit of a classic frame is inserted and counted, as
  transmitters do. In CAN FD the fixed stuff bit that opens the CRC field takes the place of
  a dynamic stuff bit due after the last data bit: only the fixed bit is sent, and the stuff
  count does not count it (ISO 11898-1:2015 as the CTU CAN FD core implements it: its
  bit stuffing unit lets the fixed stuff bit replace a pending dynamic one at the start of
  the CRC field; the standard's text was not available here to cite a clause).
- With BRS the rate switches at the BRS sample point and back at the CRC-delimiter sample
  point; at bit granularity the BRS bit is counted at the nominal rate and everything from
  ESI through the CRC delimiter at the data rate.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from functools import lru_cache
from typing import Final

from canbench.plant.can.crc import (
    CRC15_POLY,
    CRC17_INIT_ISO,
    CRC17_POLY,
    CRC21_INIT_ISO,
    CRC21_POLY,
    crc_of_int,
    crc_table,
)
from canbench.plant.can.crc import classic_crc15 as classic_crc15
from canbench.plant.kernel import NS_PER_S

# Frame-level constants in bits. One node's error flag is 6 bits; other nodes' flags overlap
# it to up to ERROR_FLAG_MAX_BITS (12) bits (the wire works the superposition out bit by bit
# in error_signalling.py); ERROR_FRAME_BITS is the shortest error frame, a log reader's bound.
ERROR_FLAG_BITS: Final = 6
ERROR_FLAG_MAX_BITS: Final = 12
ERROR_DELIMITER_BITS: Final = 8
ERROR_FRAME_BITS: Final = ERROR_FLAG_BITS + ERROR_DELIMITER_BITS  # 14
ERROR_FRAME_MAX_BITS: Final = ERROR_FLAG_MAX_BITS + ERROR_DELIMITER_BITS  # 20
OVERLOAD_FLAG_BITS: Final = 6
OVERLOAD_DELIMITER_BITS: Final = 8
OVERLOAD_FRAME_BITS: Final = OVERLOAD_FLAG_BITS + OVERLOAD_DELIMITER_BITS  # 14
INTERMISSION_BITS: Final = 3
SUSPEND_TRANSMISSION_BITS: Final = 8  # an error-passive transmitter's extra wait after intermission
EOF_BITS: Final = 7

# Linux include/linux/can/length.h field sizes, used by `worst_case_bits`.
CAN_FRAME_HEADER_SFF_BITS: Final = 19  # SOF, 11 id, RTR, IDE, r0, 4 DLC
CAN_FRAME_HEADER_EFF_BITS: Final = 39  # SOF, 11 id-A, SRR, IDE, 18 id-B, RTR, r1, r0, 4 DLC
CAN_FRAME_CRC_FIELD_BITS: Final = 16  # CRC-15 + delimiter
CAN_FRAME_FOOTER_BITS: Final = 9  # ACK slot, ACK delimiter, 7 EOF

CRC15_BITS: Final = 15
# After the stuffed region of a classic frame: CRC delimiter, ACK slot, ACK delimiter, EOF,
# intermission.
_CLASSIC_TAIL_BITS: Final = 1 + 1 + 1 + EOF_BITS + INTERMISSION_BITS  # 13
# After the CRC delimiter of an FD frame (always at the nominal rate).
_FD_NOMINAL_TAIL_BITS: Final = 1 + 1 + EOF_BITS + INTERMISSION_BITS  # 12
# FD CRC field incl. stuff count, fixed stuff bits and CRC delimiter (kernel: 28 / 33).
_FD_CRC17_FIELD_BITS: Final = 4 + 17 + 6 + 1
_FD_CRC21_FIELD_BITS: Final = 4 + 21 + 7 + 1
_FD_CRC17_FIXED_STUFF: Final = 6
_FD_CRC21_FIXED_STUFF: Final = 7
# Unstuffed bits from SOF through BRS.
_FD_SFF_PREFIX_BITS: Final = 17
_FD_EFF_PREFIX_BITS: Final = 36

FD_LENGTHS: Final = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_FD_DLC_OF_LENGTH: Final = {n: code for code, n in enumerate(FD_LENGTHS)}

MAX_STANDARD_ID: Final = 0x7FF
MAX_EXTENDED_ID: Final = 0x1FFF_FFFF

_GRAY3: Final = (0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100)


class FrameError(ValueError):
    """A frame that cannot exist on a CAN bus (bad id, length, DLC or flag combination)."""


class FrameBits:
    """Bits one frame occupies on the wire, SOF through the 3-bit intermission."""

    def __init__(
        self,
        arbitration_bits: int,
        data_phase_bits: int,
        stuff_bits: int,
        total_bits: int,
        fixed_stuff_bits: int = 0,
    ) -> None:
        # at the nominal bitrate, stuff bits and intermission included
        self.arbitration_bits = arbitration_bits
        self.data_phase_bits = data_phase_bits  # at the data bitrate (CAN FD with BRS only, else 0)
        self.stuff_bits = stuff_bits  # dynamic stuff bits
        self.total_bits = total_bits  # arbitration_bits + data_phase_bits
        # CAN FD CRC-field fixed stuff bits (included in the totals)
        self.fixed_stuff_bits = fixed_stuff_bits

    def duration_ns(self, bitrate_bps: int, data_bitrate_bps: int | None = None) -> int:
        """Time on the wire in integer ns, rounded up, including the intermission.

        t = arbitration_bits / bitrate + data_phase_bits / data_bitrate; without a data
        bitrate the data phase runs at the nominal bitrate.
        """
        if bitrate_bps <= 0:
            raise FrameError(f"bitrate must be positive, got {bitrate_bps}")
        if data_bitrate_bps is None or not self.data_phase_bits:
            return -(-self.total_bits * NS_PER_S // bitrate_bps)
        if data_bitrate_bps <= 0:
            raise FrameError(f"data bitrate must be positive, got {data_bitrate_bps}")
        num = (
            self.arbitration_bits * data_bitrate_bps + self.data_phase_bits * bitrate_bps
        ) * NS_PER_S
        return -(-num // (bitrate_bps * data_bitrate_bps))

    def first_bits_ns(self, bits: int, bitrate_bps: int, data_bitrate_bps: int) -> int:
        """Time of the frame's first `bits` bits from SOF, rounded up: with BRS the bits
        after the nominal prefix (SOF..BRS and its stuff bits) run at the data bitrate."""
        if not self.data_phase_bits:
            return -(-bits * NS_PER_S // bitrate_bps)
        prefix = self.arbitration_bits - _FD_NOMINAL_TAIL_BITS
        nominal = bits if bits < prefix else prefix
        fast = bits - nominal
        num = (nominal * data_bitrate_bps + fast * bitrate_bps) * NS_PER_S
        return -(-num // (bitrate_bps * data_bitrate_bps))


def _build_stuff_table(chunk_bits: int = 8) -> tuple[int, ...]:
    """Stuffing state machine over chunks of bits: [state << c | chunk] = state' << (c + 2) | n.

    state = last_bit * 5 + run, run 0..4 the length of the current run of last_bit on the
    wire (0 only before the first bit); n is the stuff bits (0..2) the chunk produces. An
    entry shifted right by 2 is the next state already shifted for the next chunk's index.
    """
    table = []
    for state in range(10):
        for chunk in range(1 << chunk_bits):
            last, run = divmod(state, 5)
            n = 0
            for i in range(chunk_bits - 1, -1, -1):
                bit = (chunk >> i) & 1
                run = run + 1 if bit == last else 1
                last = bit
                if run == 5:  # insert the complement; it starts the next run
                    n += 1
                    last ^= 1
                    run = 1
            table.append((last * 5 + run) << (chunk_bits + 2) | n)
    return tuple(table)


_STUFF_TABLE: Final = _build_stuff_table()
#: the last 7 bits of a classic frame's CRC-15 (its first 8 go through _STUFF_TABLE)
_STUFF_TABLE_7: Final = _build_stuff_table(7)
_CRC15_TABLE: Final = crc_table(CRC15_POLY, CRC15_BITS)


_FRAME_BITS_VALUES: Final[dict[tuple[int, int, int, int], FrameBits]] = {}


def _frame_bits_value(nominal: int, data_phase: int, stuff: int, fixed: int) -> FrameBits:
    """One shared FrameBits per distinct value: building a frozen dataclass costs more than
    the lookup, and only a few thousand distinct values exist."""
    key = (nominal, data_phase, stuff, fixed)
    value = _FRAME_BITS_VALUES.get(key)
    if value is None:
        value = _FRAME_BITS_VALUES[key] = FrameBits(
            nominal, data_phase, stuff, nominal + data_phase, fixed
        )
    return value


def count_stuff_bits(bits: str) -> int:
    """Dynamic stuff bits a transmitter inserts into the unstuffed '0'/'1' sequence."""
    if bits.strip("01"):
        raise FrameError(f"bit string must hold only '0'/'1', got {bits!r:.40}")
    return _count_stuff_int(int(bits, 2) if bits else 0, len(bits))


def _count_stuff_int(value: int, length: int) -> int:
    """Dynamic stuff bits of the length-bit MSB-first sequence held in value."""
    return _stuff_state(value, length)[1]


def _stuff_state(value: int, length: int) -> tuple[int, int]:
    """(state after the sequence, shifted for `_STUFF_TABLE`'s index; its stuff bits).

    After five equal bits a complementary bit is inserted and counts toward the next run,
    so the count is a state machine, run here a byte at a time from `_STUFF_TABLE`. The
    sequence is left-padded to whole bytes with alternating bits ending opposite its first
    bit: they make no stuff bits and leave a state in which the first real bit starts a run.
    """
    pad = -length % 8
    if pad:
        first = (value >> (length - 1)) & 1
        value |= ((0b0101010 if first else 0b1010101) & ((1 << pad) - 1)) << length
    table = _STUFF_TABLE
    state = 0
    count = 0
    for byte in value.to_bytes((length + pad) >> 3, "big"):
        entry = table[state | byte]
        count += entry & 3
        state = entry >> 2
    return state, count


def _check_id(arbitration_id: int, is_extended: bool) -> None:
    limit = MAX_EXTENDED_ID if is_extended else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= limit:
        kind = "extended (29-bit)" if is_extended else "standard (11-bit)"
        raise FrameError(f"{kind} id must be 0..0x{limit:X}, got 0x{arbitration_id:X}")


def arbitration_key(arbitration_id: int, is_extended: bool, is_remote: bool) -> int:
    """The arbitration field as an integer; the frame with the lower key wins arbitration.

    32 bits in wire order: ID-A(11), RTR (base) or SRR=1 (extended), IDE, ID-B(18), RTR
    (extended; 0 for base frames, which IDE has already decided). CAN FD frames send RRS
    (dominant) where RTR is, so they compare like classic data frames.
    """
    _check_id(arbitration_id, is_extended)
    rtr = 1 if is_remote else 0
    if is_extended:
        base = arbitration_id >> 18
        return (base << 21) | (1 << 20) | (1 << 19) | ((arbitration_id & 0x3FFFF) << 1) | rtr
    return (arbitration_id << 21) | (rtr << 20)


def worst_case_bits(data_len: int, is_extended: bool) -> int:
    """Longest classic frame with data_len bytes, intermission included (Linux length.h).

    stuffed = header + 8 * data_len + CRC field(16); stuffed + (stuffed - 1) // 4 + footer(9)
    + intermission(3): one stuff bit after the first five bits, then one every four.
    """
    if not 0 <= data_len <= 8:
        raise FrameError(f"classic CAN data length must be 0..8 bytes, got {data_len}")
    header = CAN_FRAME_HEADER_EFF_BITS if is_extended else CAN_FRAME_HEADER_SFF_BITS
    stuffed = header + 8 * data_len + CAN_FRAME_CRC_FIELD_BITS
    return stuffed + (stuffed - 1) // 4 + CAN_FRAME_FOOTER_BITS + INTERMISSION_BITS


def _as_bytes(data: object) -> bytes:
    if isinstance(data, (int, str)):
        raise FrameError(f"frame data must be bytes-like, got {type(data).__name__}")
    try:
        return bytes(data)  # type: ignore[call-overload]
    except (TypeError, ValueError) as exc:
        raise FrameError(f"frame data must be bytes-like: {exc}") from None


def frame_bits(
    arbitration_id: int,
    data: object,
    *,
    is_extended: bool = False,
    is_remote: bool = False,
    dlc: int | None = None,
    is_fd: bool = False,
    bitrate_switch: bool = False,
    error_state_indicator: bool = False,
) -> FrameBits:
    """Exact wire bits of one data or remote frame; raises FrameError for impossible frames.

    dlc: classic data frames take len(data) (or 9..15 with 8 bytes, which ISO reads as 8);
    remote frames take any 0..15 with empty data (default 0); FD frames accept either the
    byte length (python-can's convention) or the 4-bit code matching len(data).
    Results are cached, so repeated frames cost one dict lookup. `data` is any bytes-like
    object; anything else raises FrameError.
    """
    return _frame_bits(
        arbitration_id,
        data if type(data) is bytes else _as_bytes(data),
        is_extended,
        is_remote,
        dlc,
        is_fd,
        bitrate_switch,
        error_state_indicator,
    )


@lru_cache(maxsize=8192)
def _frame_bits(
    arbitration_id: int,
    data: bytes,
    is_extended: bool,
    is_remote: bool,
    dlc: int | None,
    is_fd: bool,
    bitrate_switch: bool,
    error_state_indicator: bool,
) -> FrameBits:
    _check_id(arbitration_id, is_extended)
    if is_fd:
        return _fd_frame_bits(
            arbitration_id, data, is_extended, is_remote, dlc, bitrate_switch, error_state_indicator
        )
    if bitrate_switch or error_state_indicator:
        raise FrameError("bitrate_switch and error_state_indicator exist only in CAN FD frames")
    header = _classic_header(arbitration_id, data, is_extended, is_remote, dlc)
    n = len(data)
    nbits = (CAN_FRAME_HEADER_EFF_BITS if is_extended else CAN_FRAME_HEADER_SFF_BITS) + 8 * n
    message = (header << (8 * n)) | int.from_bytes(data, "big") if n else header
    crc = crc_of_int(message, nbits, CRC15_POLY, CRC15_BITS)
    width = nbits + CRC15_BITS
    stuff = _count_stuff_int((message << CRC15_BITS) | crc, width)
    total = width + stuff + _CLASSIC_TAIL_BITS
    return _frame_bits_value(total, 0, stuff, 0)


#: (id << 4 | data length) -> (CRC register, stuffing state, stuff bits) after SOF..DLC of a
#: classic data frame with an 11-bit id (at most 2048 x 9 entries)
_BASE_HEADERS: Final[dict[int, tuple[int, int, int]]] = {}


def classic_frame_bits(arbitration_id: int, data: bytes) -> FrameBits:
    """`frame_bits(arbitration_id, data)` of a classic data frame with an 11-bit id, DLC =
    len(data): the frames firmware sends. The CRC register and the stuffing state after the
    header come from a cache; the data bytes and the CRC then run through the byte tables, so
    a new payload costs a few table lookups a byte instead of the whole frame's arithmetic."""
    n = len(data)
    if n > 8:
        raise FrameError(f"classic CAN data is 0..8 bytes, got {n} (use is_fd for more)")
    key = (arbitration_id << 4) | n
    header = _BASE_HEADERS.get(key)
    if header is None:
        _check_id(arbitration_id, False)
        bits = _classic_header(arbitration_id, data, False, False, None)
        state, stuff = _stuff_state(bits, CAN_FRAME_HEADER_SFF_BITS)
        crc = crc_of_int(bits, CAN_FRAME_HEADER_SFF_BITS, CRC15_POLY, CRC15_BITS)
        header = _BASE_HEADERS[key] = (crc, state, stuff)
    crc, state, stuff = header
    crc_table, stuff_table = _CRC15_TABLE, _STUFF_TABLE
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[(crc >> 7) ^ byte]
        entry = stuff_table[state | byte]
        stuff += entry & 3
        state = entry >> 2
    entry = stuff_table[state | (crc >> 7)]  # the CRC's first 8 bits, then its last 7
    stuff += entry & 3
    stuff += _STUFF_TABLE_7[(entry >> 3) | (crc & 0x7F)] & 3
    row = _CLASSIC_BITS[n]
    result = row[stuff]
    if result is None:
        total = CAN_FRAME_HEADER_SFF_BITS + 8 * n + CRC15_BITS + stuff + _CLASSIC_TAIL_BITS
        result = row[stuff] = _frame_bits_value(total, 0, stuff, 0)
    return result


#: classic_frame_bits' results by data length and stuff bits (at most (19 + 64 + 15 - 1) // 4
#: = 24): two list indexings instead of `_frame_bits_value`'s tuple key, which was the larger
#: part of the function's cost
_CLASSIC_BITS: Final[list[list[FrameBits | None]]] = [[None] * 32 for _ in range(9)]


def _classic_header(
    arbitration_id: int, data: bytes, is_extended: bool, is_remote: bool, dlc: int | None
) -> int:
    """SOF..DLC of a classic frame as an int (SOF, dominant, is the implicit top zero)."""
    n = len(data)
    if is_remote:
        if n:
            raise FrameError(f"a remote frame carries no data, got {n} bytes")
        if dlc is None:
            dlc = 0
        elif not 0 <= dlc <= 15:
            raise FrameError(f"DLC must be 0..15, got {dlc}")
        rtr = 1
    else:
        if n > 8:
            raise FrameError(f"classic CAN data is 0..8 bytes, got {n} (use is_fd for more)")
        if dlc is None:
            dlc = n
        elif dlc != n and not (n == 8 and 9 <= dlc <= 15):
            raise FrameError(f"DLC {dlc} does not match {n} data bytes")
        rtr = 0
    if is_extended:
        # ID-A(11) SRR=1 IDE=1 ID-B(18) RTR r1 r0 DLC(4)
        base = arbitration_id >> 18
        ext = arbitration_id & 0x3FFFF
        return (base << 27) | (0b11 << 25) | (ext << 7) | (rtr << 6) | dlc
    # ID(11) RTR IDE=0 r0=0 DLC(4)
    return (arbitration_id << 7) | (rtr << 6) | dlc


def _fd_dlc(data: bytes, dlc: int | None) -> int:
    n = len(data)
    code = _FD_DLC_OF_LENGTH.get(n)
    if code is None:
        raise FrameError(f"CAN FD data length must be one of {FD_LENGTHS}, got {n}")
    if dlc is not None and dlc != n and dlc != code:
        raise FrameError(f"DLC {dlc} does not match {n} CAN FD data bytes (code {code})")
    return code


def _fd_header(
    arbitration_id: int, is_extended: bool, brs: bool, esi: bool, code: int
) -> tuple[int, int, int]:
    """(header int, header bits, bits SOF..BRS) of an FD frame; RRS and res dominant."""
    flags = (1 << 7) | (int(bool(brs)) << 5) | (int(bool(esi)) << 4) | code  # FDF res BRS ESI
    if is_extended:
        # ID-A(11) SRR=1 IDE=1 ID-B(18) RRS FDF res BRS ESI DLC(4)
        base = arbitration_id >> 18
        ext = arbitration_id & 0x3FFFF
        header = (base << 29) | (0b11 << 27) | (ext << 9) | flags
        return header, 41, _FD_EFF_PREFIX_BITS
    # ID(11) RRS IDE=0 FDF res BRS ESI DLC(4)
    return (arbitration_id << 10) | flags, 22, _FD_SFF_PREFIX_BITS


def _fd_frame_bits(
    arbitration_id: int,
    data: bytes,
    is_extended: bool,
    is_remote: bool,
    dlc: int | None,
    brs: bool,
    esi: bool,
) -> FrameBits:
    if is_remote:
        raise FrameError("CAN FD has no remote frames")
    code = _fd_dlc(data, dlc)
    header, header_bits, prefix_bits = _fd_header(arbitration_id, is_extended, brs, esi, code)
    n = len(data)
    width = header_bits + 8 * n
    message = (header << (8 * n)) | int.from_bytes(data, "big") if n else header
    stuff = _fd_dynamic_stuff(message, width)
    if n > 16:
        crc_field, fixed = _FD_CRC21_FIELD_BITS, _FD_CRC21_FIXED_STUFF
    else:
        crc_field, fixed = _FD_CRC17_FIELD_BITS, _FD_CRC17_FIXED_STUFF
    if brs:
        # res then BRS: the run at BRS is at most two bits long, so no stuff bit falls right
        # after BRS and the prefix count splits the stuff bits exactly.
        prefix_stuff = _count_stuff_int(message >> (width - prefix_bits), prefix_bits)
        nominal = prefix_bits + prefix_stuff + _FD_NOMINAL_TAIL_BITS
        data_phase = width - prefix_bits + stuff - prefix_stuff + crc_field
    else:
        nominal = width + stuff + crc_field + _FD_NOMINAL_TAIL_BITS
        data_phase = 0
    return _frame_bits_value(nominal, data_phase, stuff, fixed)


def _fd_dynamic_stuff(message: int, width: int) -> int:
    """Dynamic stuff bits of an FD frame's SOF..data: a stuff bit due after the last data bit
    is not sent, the fixed stuff bit at the start of the CRC field takes its place."""
    state, stuff = _stuff_state(message, width)
    last_on_wire = (state >> 8) // 5  # a stuff bit just inserted is the complement of the data
    return stuff - 1 if last_on_wire != message & 1 else stuff


def _stuff(bits: str) -> str:
    """Insert dynamic stuff bits, one bit at a time (the definition, for frame_bitstream)."""
    out = []
    last = ""
    run = 0
    for bit in bits:
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            last = "1" if bit == "0" else "0"
            out.append(last)
            run = 1
    return "".join(out)


def frame_bitstream(
    arbitration_id: int,
    data: bytes,
    *,
    is_extended: bool = False,
    is_remote: bool = False,
    dlc: int | None = None,
    is_fd: bool = False,
    bitrate_switch: bool = False,
    error_state_indicator: bool = False,
) -> str:
    """The frame as transmitted, SOF through intermission, '0' dominant / '1' recessive.

    Slow (bit-by-bit), for inspection and tests; `frame_bits` is the hot-path count. The ACK
    slot is dominant, as seen on a bus where some receiver acknowledges. For FD frames the
    CRC covers the dynamically stuffed SOF..data bits and the stuff count (not the fixed
    stuff bits) from the ISO initial value.
    """
    region, _, _ = stuffed_region(
        arbitration_id,
        data,
        is_extended=is_extended,
        is_remote=is_remote,
        dlc=dlc,
        is_fd=is_fd,
        bitrate_switch=bitrate_switch,
        error_state_indicator=error_state_indicator,
    )
    return region + "1" + "0" + "1" + "1" * EOF_BITS + "1" * INTERMISSION_BITS  # CRC del .. IFS


def stuffed_region(
    arbitration_id: int,
    data: bytes,
    *,
    is_extended: bool = False,
    is_remote: bool = False,
    dlc: int | None = None,
    is_fd: bool = False,
    bitrate_switch: bool = False,
    error_state_indicator: bool = False,
) -> tuple[str, int, tuple[int, ...]]:
    """(SOF through the last CRC bit as sent, where dynamic stuffing ends, the positions of
    the CAN FD CRC field's fixed stuff bits): what the error signalling checks bit by bit."""
    data = _as_bytes(data) if type(data) is not bytes else data
    frame_bits(  # validates
        arbitration_id,
        data,
        is_extended=is_extended,
        is_remote=is_remote,
        dlc=dlc,
        is_fd=is_fd,
        bitrate_switch=bitrate_switch,
        error_state_indicator=error_state_indicator,
    )
    n = len(data)
    if not is_fd:
        header = _classic_header(arbitration_id, data, is_extended, is_remote, dlc)
        hbits = CAN_FRAME_HEADER_EFF_BITS if is_extended else CAN_FRAME_HEADER_SFF_BITS
        unstuffed = format(header, f"0{hbits}b") + "".join(format(b, "08b") for b in data)
        crc = classic_crc15(unstuffed)
        region = _stuff(unstuffed + format(crc, "015b"))
        return region, len(region), ()
    code = _fd_dlc(data, dlc)
    header, hbits, _ = _fd_header(
        arbitration_id, is_extended, bitrate_switch, error_state_indicator, code
    )
    unstuffed = format(header, f"0{hbits}b") + "".join(format(b, "08b") for b in data)
    stuffed = _stuff(unstuffed)
    if stuffed[-1] != unstuffed[-1]:  # a stuff bit due after the data: the fixed one replaces it
        stuffed = stuffed[:-1]
    count = len(stuffed) - len(unstuffed)
    gray = _GRAY3[count % 8]
    parity = bin(gray).count("1") & 1
    stuff_count = format((gray << 1) | parity, "04b")
    crc_input = stuffed + stuff_count
    if n > 16:
        width, crc = (
            21,
            crc_of_int(int(crc_input, 2), len(crc_input), CRC21_POLY, 21, CRC21_INIT_ISO),
        )
    else:
        width, crc = (
            17,
            crc_of_int(int(crc_input, 2), len(crc_input), CRC17_POLY, 17, CRC17_INIT_ISO),
        )
    out = [stuffed]
    fixed: list[int] = []
    position = len(stuffed)
    last = stuffed[-1]
    # Fixed stuff bit before the stuff count and after every 4 bits of stuff count + CRC.
    field = stuff_count + format(crc, f"0{width}b")
    for i in range(0, len(field), 4):
        last = "1" if last == "0" else "0"
        chunk = field[i : i + 4]
        out.append(last + chunk)
        fixed.append(position)
        position += 1 + len(chunk)
        last = chunk[-1]
    return "".join(out), len(stuffed), tuple(fixed)
