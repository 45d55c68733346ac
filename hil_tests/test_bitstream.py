"""Exact CAN frame bit lengths: stuffing, CRC-15, kernel worst cases, arbitration, FD timing."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from canbench.plant.can.bitstream import (
    ERROR_FRAME_BITS,
    INTERMISSION_BITS,
    FrameBits,
    FrameError,
    arbitration_key,
    classic_crc15,
    classic_frame_bits,
    count_stuff_bits,
    frame_bits,
    frame_bitstream,
    worst_case_bits,
)
from canbench.plant.can.controller import frame_bits_of
from canbench.plant.can.crc import CRC17_POLY, CRC21_POLY, crc_of_int, fd_crc17, fd_crc21
from canbench.plant.can.message import frame_of

CLASSIC_TAIL = 13  # CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 intermission
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
TAIL = " 1 0 1 1111111 111"  # CRC delimiter, ACK slot (dominant), ACK delimiter, EOF, IFS


def spaced(bits: str) -> str:
    """A bit string written with spaces between fields."""
    return bits.replace(" ", "")


# --- independent references, one bit at a time ---------------------------------------------


def ref_stuff(bits: str) -> str:
    """Insert a complementary bit after five equal bits; it counts toward the next run.

    Written from the rule, not from the code under test: look back at what has been sent."""
    out = ""
    for bit in bits:
        out += bit
        if len(out) >= 5 and len(set(out[-5:])) == 1:
            out += "1" if bit == "0" else "0"
    return out


def ref_destuff(wire: str) -> str:
    """Undo stuffing, checking every stuff bit is where and what the rule says."""
    out, last, run, i = [], None, 0, 0
    while i < len(wire):
        bit = wire[i]
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        i += 1
        if run == 5 and i < len(wire):
            assert wire[i] != bit, f"missing stuff bit at {i}"
            last, run = wire[i], 1
            i += 1
    return "".join(out)


def ref_crc15(bits: str) -> int:
    """CRC-15 as the Bosch CAN 2.0 spec writes it: a 15-bit shift register, poly 0x4599."""
    reg = 0
    for bit in bits:
        nxt = int(bit) ^ (reg >> 14)
        reg = (reg << 1) & 0x7FFF
        if nxt:
            reg ^= 0x4599
    return reg


def unstuffed_classic(ident: int, data: bytes, extended: bool, remote: bool, dlc: int) -> str:
    """SOF..end of data of a classic frame, written field by field."""
    if extended:
        head = (
            "0"
            + format(ident >> 18, "011b")
            + "1"  # SRR
            + "1"  # IDE
            + format(ident & 0x3FFFF, "018b")
            + ("1" if remote else "0")  # RTR
            + "00"  # r1 r0
        )
    else:
        head = "0" + format(ident, "011b") + ("1" if remote else "0") + "0" + "0"  # RTR IDE r0
    return head + format(dlc, "04b") + "".join(format(b, "08b") for b in data)


# --- hand-computed frames --------------------------------------------------------------------


def test_all_zero_standard_frame_stuffing_by_hand():
    # id 0x000, 8 bytes 0x00. Stuffed region, unstuffed (98 bits):
    #   SOF 0 | ID 00000000000 | RTR 0 IDE 0 r0 0 | DLC 1000 | 64 x 0 | CRC 001010001011011
    #   runs: 15 zeros, '1', 3 + 64 + 2 = 69 zeros, then CRC tail 1010001011011 (no run > 3)
    # 15 zeros: stuff after the 5th, 10th, 15th -> 3; the third stuff bit is a '1' and the
    #   DLC '1' joins its run (2 bits, nothing more).
    # 69 zeros start fresh: a stuff bit after every 5 -> 13.
    # 3 + 13 = 16 stuff bits; 98 + 16 + 13 tail = 127 bits.
    crc = classic_crc15("0" * 15 + "1000" + "0" * 64)
    assert format(crc, "015b") == "001010001011011"
    fb = frame_bits(0x000, bytes(8))
    assert (fb.stuff_bits, fb.total_bits, fb.arbitration_bits, fb.data_phase_bits) == (
        16,
        127,
        127,
        0,
    )
    assert (
        frame_bitstream(0x000, bytes(8))
        == spaced(
            "00000 1 00000 1 00000 1"  # SOF, ID, RTR, IDE, r0: 15 zeros, a stuff '1' after each 5
            " 1"  # DLC's '1', in the run the last stuff bit started
            + " 00000 1"
            * 13  # DLC 000, 64 data zeros, CRC 00: 69 zeros, 13 stuff bits ...
            + " 0000"  # ... and 4 left over
            " 1010001011011"  # rest of the CRC
             + TAIL
        )
    )


def test_all_recessive_id_remote_frame_by_hand():
    # id 0x7FF remote, DLC 0 (34-bit stuffed region):
    #   SOF 0 | ID 11111111111 | RTR 1 | IDE 0 r0 0 | DLC 0000 | CRC 101010011101010
    #   runs: '0', 12 ones (ID + RTR), 6 zeros (IDE, r0, DLC), CRC with no run over 3.
    # 12 ones: stuff after the 5th and 10th -> 2; 6 zeros: stuff after the 5th -> 1.
    # 3 stuff bits; 34 + 3 + 13 = 50 bits.
    bits = "0" + "1" * 12 + "0" * 6
    assert format(classic_crc15(bits), "015b") == "101010011101010"
    fb = frame_bits(0x7FF, b"", is_remote=True)
    assert (fb.stuff_bits, fb.total_bits) == (3, 50)
    assert frame_bitstream(0x7FF, b"", is_remote=True) == spaced(
        "0 11111 0 11111 0 11"  # SOF, 12 recessive (ID, RTR), 2 stuff bits
        " 00000 1 0"  # IDE r0 DLC: 6 zeros, 1 stuff bit
        " 101010011101010" + TAIL  # CRC
    )


def test_alternating_id_one_byte_by_hand():
    # id 0x555, data 0xAA (42-bit stuffed region):
    #   SOF 0 | ID 10101010101 | RTR 0 IDE 0 r0 0 | DLC 0001 | 10101010 | CRC 111100000000010
    #   runs of note: 6 zeros (RTR, IDE, r0, DLC 000) -> 1 stuff; '11' (DLC 1, data 1);
    #   CRC 1111 (4, fresh run: no stuff), then 9 zeros -> 1 stuff.
    # 2 stuff bits; 42 + 2 + 13 = 57 bits.
    fb = frame_bits(0x555, b"\xaa")
    assert (fb.stuff_bits, fb.total_bits) == (2, 57)
    assert frame_bitstream(0x555, b"\xaa") == spaced(
        "0 10101010101 00000 1 0 1"  # SOF, ID, RTR IDE r0 DLC 000 + stuff, DLC 0 1
        " 10101010"  # data
        " 1111 00000 1 0000 10" + TAIL  # CRC: 4 ones, 9 zeros with a stuff bit after 5
    )


def test_stuff_bit_counts_toward_next_run():
    # 00000 1111 0000: after 5 zeros a '1' is stuffed; with the next four ones that makes
    # five ones -> a '0' is stuffed; with four zeros that is five zeros -> a '1' is stuffed.
    # Wire: 00000(1)1111(0)0000(1): 3 stuff bits, where runs // 5 alone would say 1.
    assert count_stuff_bits("0000011110000") == 3
    assert ref_stuff("0000011110000") == spaced("00000 1 1111 0 0000 1")
    assert count_stuff_bits("") == 0
    assert count_stuff_bits("0000") == 0
    assert count_stuff_bits("00000") == 1  # a stuff bit after the last bit is still sent


@given(st.text(alphabet="01", max_size=200))
def test_stuff_count_matches_bit_by_bit_reference(bits):
    assert count_stuff_bits(bits) == len(ref_stuff(bits)) - len(bits)


@given(
    st.lists(st.tuples(st.sampled_from("01"), st.integers(1, 15)), max_size=30).map(
        lambda runs: "".join(b * k for b, k in runs)
    )
)
def test_stuff_count_on_long_runs_matches_reference(bits):
    assert count_stuff_bits(bits) == len(ref_stuff(bits)) - len(bits)


# --- CRC -------------------------------------------------------------------------------------


def test_crc15_published_check_value():
    # CRC-15/CAN (RevEng catalogue: poly 0x4599, init 0, no reflection) of ASCII "123456789".
    bits = "".join(format(b, "08b") for b in b"123456789")
    assert classic_crc15(bits) == 0x059E
    assert ref_crc15(bits) == 0x059E


def test_fd_crc_polynomials_published_check_values():
    # CRC-17/CAN-FD 0x04F03 and CRC-21/CAN-FD 0x0ED841 (RevEng, zero initial value).
    m = int.from_bytes(b"123456789", "big")
    assert crc_of_int(m, 72, CRC17_POLY, 17) == 0x04F03
    assert crc_of_int(m, 72, CRC21_POLY, 21) == 0x0ED841


@given(st.text(alphabet="01", max_size=300))
def test_crc15_matches_shift_register_and_leaves_zero_residue(bits):
    crc = classic_crc15(bits)
    assert crc == ref_crc15(bits)
    assert classic_crc15(bits + format(crc, "015b")) == 0


@given(st.text(alphabet="01", min_size=1, max_size=300))
def test_fd_crcs_match_shift_register_with_iso_initial_value(bits):
    def ref(poly: int, width: int) -> int:
        reg = 1 << (width - 1)
        for bit in bits:
            nxt = int(bit) ^ (reg >> (width - 1))
            reg = (reg << 1) & ((1 << width) - 1)
            if nxt:
                reg ^= poly
        return reg

    assert fd_crc17(bits) == ref(CRC17_POLY, 17)
    assert fd_crc21(bits) == ref(CRC21_POLY, 21)


def test_crc_rejects_non_bit_strings():
    with pytest.raises(ValueError):
        classic_crc15("0102")


# --- whole frames against the wire bitstream and the kernel figures --------------------------

classic_frames = st.one_of(
    st.tuples(st.integers(0, 0x7FF), st.just(False)),
    st.tuples(st.integers(0, 0x1FFF_FFFF), st.just(True)),
).flatmap(
    lambda idx: st.tuples(
        st.just(idx[0]), st.just(idx[1]), st.booleans(), st.binary(max_size=8), st.integers(0, 15)
    )
)


@given(classic_frames)
def test_classic_frame_is_its_real_bitstream(frame):
    ident, extended, remote, data, remote_dlc = frame
    data = b"" if remote else data
    dlc = remote_dlc if remote else len(data)
    fb = frame_bits(ident, data, is_extended=extended, is_remote=remote, dlc=dlc)
    wire = frame_bitstream(ident, data, is_extended=extended, is_remote=remote, dlc=dlc)
    unstuffed = unstuffed_classic(ident, data, extended, remote, dlc)
    region = unstuffed + format(ref_crc15(unstuffed), "015b")
    assert wire[-CLASSIC_TAIL:] == "1011111111111"
    stuffed = wire[:-CLASSIC_TAIL]
    assert "000000" not in stuffed and "111111" not in stuffed
    assert ref_destuff(stuffed) == region
    assert fb.total_bits == len(wire) == fb.arbitration_bits
    assert fb.stuff_bits == len(stuffed) - len(region)
    assert fb.data_phase_bits == 0


@given(ident=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_classic_fast_path_is_the_real_bitstream(ident, data):
    # firmware's frames take classic_frame_bits: header state from a cache, then byte tables
    wire = frame_bitstream(ident, data, is_extended=False, is_remote=False, dlc=len(data))
    fb = classic_frame_bits(ident, data)
    assert fb.total_bits == len(wire)
    assert fb == frame_bits(ident, data)


@pytest.mark.parametrize("ident", [0x000, 0x7FF])
@pytest.mark.parametrize("fill", [0x00, 0xFF])
def test_classic_fast_path_holds_for_the_most_stuffed_frames(ident, fill):
    data = bytes([fill]) * 8  # runs of equal bits: a stuff bit every four bits
    fb = classic_frame_bits(ident, data)
    assert fb == frame_bits(ident, data)
    assert fb.total_bits == len(frame_bitstream(ident, data, dlc=8))


@pytest.mark.parametrize(("ident", "data"), [(0x800, b""), (-1, b"\x01"), (0x123, bytes(9))])
def test_classic_fast_path_refuses_what_frame_bits_refuses(ident, data):
    with pytest.raises(FrameError):
        frame_bits(ident, data)
    with pytest.raises(FrameError):
        classic_frame_bits(ident, data)


@given(classic_frames)
def test_no_classic_frame_exceeds_kernel_worst_case(frame):
    ident, extended, remote, data, remote_dlc = frame
    if remote:
        fb = frame_bits(ident, b"", is_extended=extended, is_remote=True, dlc=remote_dlc)
        assert fb.total_bits <= worst_case_bits(0, extended)
    else:
        fb = frame_bits(ident, data, is_extended=extended)
        assert fb.total_bits <= worst_case_bits(len(data), extended)
        unstuffed = (39 if extended else 19) + 8 * len(data) + 15 + CLASSIC_TAIL
        assert fb.total_bits - fb.stuff_bits == unstuffed


def test_kernel_reference_figures():
    # REFERENCE 4 / linux can/length.h: 8-byte standard 111 unstuffed, 135 worst case;
    # extended 131 / 160. Worst case: stuffed = 19 (or 39) + 64 + 16, + (stuffed - 1) // 4.
    assert worst_case_bits(8, False) == 135 == 111 + (19 + 64 + 16 - 1) // 4
    assert worst_case_bits(8, True) == 160 == 131 + (39 + 64 + 16 - 1) // 4
    assert worst_case_bits(0, False) == 55  # 35 + 8 + 9 + 3
    assert [worst_case_bits(n, False) for n in range(9)] == [
        s + (s - 1) // 4 + 12 for s in (35 + 8 * n for n in range(9))
    ]
    for extended, unstuffed in ((False, 111), (True, 131)):
        fb = frame_bits(0x55, bytes(8), is_extended=extended)
        assert fb.total_bits - fb.stuff_bits == unstuffed
    # 1 Mbit/s: 7,400 to 9,000 8-byte standard frames a second at most.
    assert 10**9 // FrameBits(111, 0, 0, 111).duration_ns(1_000_000) == 9009
    assert 10**9 // FrameBits(135, 0, 24, 135).duration_ns(1_000_000) == 7407


def test_adversarial_frames_come_close_to_the_kernel_bound():
    # The kernel bound (24 stuff bits standard, 29 extended, at 8 bytes) is not reachable:
    # with IDE/r0/DLC fixed, a dynamic programme over the stuffing state with every other
    # bit free (CRC included) gives at most 23 / 28. These frames were found by a local
    # search over id and data with the real CRC.
    std = frame_bits(0x0F8, bytes.fromhex("3c3c3c183c3c3c3c"))
    ext = frame_bits(0x1F0C3C0C, bytes.fromhex("3c3c3c3c3d7c3c3c"), is_extended=True)
    assert std.stuff_bits >= 20 and std.total_bits >= worst_case_bits(8, False) - 4
    assert ext.stuff_bits >= 25 and ext.total_bits >= worst_case_bits(8, True) - 4
    # The naive "all zeros" frame stuffs only every fifth bit.
    assert frame_bits(0, bytes(8)).stuff_bits == 16


# --- arbitration -----------------------------------------------------------------------------


def test_arbitration_lower_id_wins():
    assert arbitration_key(0x100, False, False) < arbitration_key(0x101, False, False)
    assert arbitration_key(0x000, False, True) < arbitration_key(0x001, False, False)
    assert arbitration_key(0x100, True, False) < arbitration_key(0x101, True, False)


def test_arbitration_standard_beats_extended_with_same_base_id():
    base = 0x123
    ext_id = base << 18  # the lowest extended id with that base
    assert arbitration_key(base, False, False) < arbitration_key(ext_id, True, False)
    # A standard remote frame sends RTR recessive where the extended frame sends SRR
    # recessive; the standard frame's dominant IDE then wins.
    assert arbitration_key(base, False, True) < arbitration_key(ext_id, True, False)
    # A lower base id still wins over a higher one, whatever the format.
    assert arbitration_key((base - 1) << 18 | 0x3FFFF, True, True) < arbitration_key(
        base, False, False
    )


def test_arbitration_data_beats_remote_with_same_id():
    assert arbitration_key(0x123, False, False) < arbitration_key(0x123, False, True)
    assert arbitration_key(0x1234567, True, False) < arbitration_key(0x1234567, True, True)


@given(
    st.tuples(st.integers(0, 0x1FFF_FFFF), st.booleans(), st.booleans()),
    st.tuples(st.integers(0, 0x1FFF_FFFF), st.booleans(), st.booleans()),
)
def test_arbitration_key_is_the_first_differing_wire_bit(a, b):
    def field(ident, extended, remote):
        if not extended:
            ident &= 0x7FF
        wire = unstuffed_classic(ident, b"", extended, remote, 0)
        return wire[1:33] if extended else wire[1:14]  # ID..RTR, ID..IDE

    ka = arbitration_key(a[0] if a[1] else a[0] & 0x7FF, a[1], a[2])
    kb = arbitration_key(b[0] if b[1] else b[0] & 0x7FF, b[1], b[2])
    fa, fb = field(*a), field(*b)
    n = min(len(fa), len(fb))
    if fa[:n] == fb[:n]:
        assert (ka == kb) == (fa == fb)
    else:
        assert (ka < kb) == (fa[:n] < fb[:n])


# --- CAN FD ----------------------------------------------------------------------------------


@given(
    st.booleans(),
    st.integers(0, 0x1FFF_FFFF),
    st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
    st.booleans(),
    st.booleans(),
)
def test_fd_frame_lengths(extended, ident, data, brs, esi):
    ident = ident if extended else ident & 0x7FF
    kw = dict(is_extended=extended, is_fd=True, bitrate_switch=brs, error_state_indicator=esi)
    fb = frame_bits(ident, data, **kw)
    wire = frame_bitstream(ident, data, **kw)
    assert fb.total_bits == len(wire)
    # Kernel: header 22 / 41, CRC field 28 (CRC-17) / 33 (CRC-21), footer 9, intermission 3.
    crc_field = 33 if len(data) > 16 else 28
    header = 41 if extended else 22
    assert fb.fixed_stuff_bits == (7 if len(data) > 16 else 6)
    assert fb.total_bits - fb.stuff_bits == header + 8 * len(data) + crc_field + 9 + 3
    if brs:
        prefix = 36 if extended else 17  # SOF..BRS
        assert fb.arbitration_bits == prefix + count_stuff_bits(wire_prefix(wire, prefix)) + 12
        assert fb.data_phase_bits == fb.total_bits - fb.arbitration_bits
    else:
        assert fb.data_phase_bits == 0


def wire_prefix(wire: str, n: int) -> str:
    """The first n unstuffed bits of a stuffed wire string."""
    return ref_destuff(wire[: n + n // 4 + 2])[:n]


def test_fd_brs_is_shorter_than_without():
    data = bytes(range(64))
    slow = frame_bits(0x123, data, is_fd=True)
    fast = frame_bits(0x123, data, is_fd=True, bitrate_switch=True)
    assert slow.total_bits == fast.total_bits
    assert fast.duration_ns(500_000, 2_000_000) < slow.duration_ns(500_000, 2_000_000)
    # Exact: nominal bits at 2 us, data-phase bits at 0.5 us.
    assert fast.duration_ns(500_000, 2_000_000) == (
        fast.arbitration_bits * 2000 + fast.data_phase_bits * 500
    )
    # Without a data bitrate the data phase runs at the nominal rate.
    assert fast.duration_ns(500_000) == slow.duration_ns(500_000) == slow.total_bits * 2000


# --- durations and constants ------------------------------------------------------------------


def test_duration_at_one_megabit():
    fb = frame_bits(0x123, bytes(range(8)))
    assert fb.duration_ns(1_000_000) == fb.total_bits * 1000 >= 111_000
    assert FrameBits(1, 0, 0, 1).duration_ns(3) == 333_333_334  # rounded up
    with pytest.raises(ValueError):
        fb.duration_ns(0)


def test_constants():
    assert ERROR_FRAME_BITS == 14
    assert INTERMISSION_BITS == 3


def test_repeated_frames_are_cached_and_bytes_like_data_accepted():
    a = frame_bits(0x321, b"\x01\x02\x03")
    assert frame_bits(0x321, bytearray(b"\x01\x02\x03")) is a
    assert frame_bits(0x321, memoryview(b"\x01\x02\x03")) is a


# --- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, kwargs",
    [
        ((0x800, b""), {}),
        ((-1, b""), {}),
        ((0x2000_0000, b""), {"is_extended": True}),
        ((0x1, bytes(9)), {}),
        ((0x1, b"\x00"), {"is_remote": True}),
        ((0x1, b""), {"is_remote": True, "dlc": 16}),
        ((0x1, b"\x00\x00"), {"dlc": 3}),
        ((0x1, bytes(8)), {"dlc": 16}),
        ((0x1, b""), {"is_fd": True, "is_remote": True}),
        ((0x1, bytes(9)), {"is_fd": True}),
        ((0x1, bytes(65)), {"is_fd": True}),
        ((0x1, bytes(12)), {"is_fd": True, "dlc": 10}),
        ((0x1, b""), {"bitrate_switch": True}),
        ((0x1, b""), {"error_state_indicator": True}),
        ((0x1, 5), {}),
        ((0x1, "ab"), {}),
    ],
)
def test_invalid_frames_raise_value_error(args, kwargs):
    with pytest.raises(ValueError) as info:
        frame_bits(*args, **kwargs)
    assert isinstance(info.value, FrameError)
    assert "\n" not in str(info.value)


def test_valid_dlc_spellings():
    # DLC 9..15 with 8 bytes: the same 8 data bytes, only the DLC bits (and so stuffing) differ.
    long_dlc = frame_bits(0x1, bytes(8), dlc=15)
    assert long_dlc.total_bits - long_dlc.stuff_bits == 111
    assert long_dlc.total_bits == len(frame_bitstream(0x1, bytes(8), dlc=15))
    # FD: python-can gives the byte length, the wire carries the code; both are accepted.
    assert frame_bits(0x1, bytes(12), is_fd=True, dlc=12) == frame_bits(
        0x1, bytes(12), is_fd=True, dlc=9
    )
    remote = frame_bits(0x1, b"", is_remote=True, dlc=8)
    assert remote.total_bits - remote.stuff_bits == 19 + 15 + 13
    with pytest.raises(ValueError):
        arbitration_key(0x800, False, False)


@given(
    ident=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
)
def test_controller_counts_a_message_as_the_bitstream_does(ident, data, extended, remote):
    # the controller reads a python-can Message's fields once, then counts them
    msg = can.Message(
        arbitration_id=ident,
        data=b"" if remote else data,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=len(data),
    )
    expected = frame_bits(
        ident,
        b"" if remote else data,
        is_extended=extended,
        is_remote=remote,
        dlc=len(data),
    )
    assert frame_bits_of(frame_of(msg)) == expected


def test_controller_still_refuses_a_bad_standard_identifier():
    msg = can.Message(arbitration_id=0x800, data=b"\x01", is_extended_id=False, check=False)
    with pytest.raises(FrameError):
        frame_bits_of(frame_of(msg))
