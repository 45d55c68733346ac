"""CiA 301 details of the one CANopen stack beyond SDO: reset communication, SYNC length and
period, RPDO length errors and their reset, TPDO remote frames and transmission types 0 and
252-255, error behaviour 0x1029. The device is the drive's CANopen layer on the raw-frame
`Bench` of test_canopen_device; each test's docstring says the rule it checks.
"""

from __future__ import annotations

import struct

import can
import pytest

from canbench.firmware.canopen import cob_id
from canbench.firmware.canopen.emcy import ERROR_REGISTER_CURRENT
from canbench.firmware.canopen.nmt_slave import NmtState
from hil_tests.test_canopen_device import MASTER, NODE, Bench

SERIAL = 0x00C0FFEE
TPDO1 = cob_id.TPDO1_BASE + NODE


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def emcys(bench: Bench, since_s: float = 0.0) -> list[tuple[int, int]]:
    """(error code, error register) of each EMCY the node sent since `since_s`."""
    return [struct.unpack_from("<HB", m.data) for m in bench.from_node(cob_id.EMCY_BASE, since_s)]


def u32(answer: bytes) -> int:
    return struct.unpack_from("<I", answer, 4)[0]


def sync(bench: Bench, data: bytes = b"") -> None:
    bench.send(cob_id.SYNC, data)
    bench.kernel.run_for(0.003)


def test_reset_communication_keeps_the_serial_number_and_the_error_register_in_step():
    """CiA 301 7.3.2.2.1: reset communication sets the communication parameters to their
    power-on values; the identity (0x1018) and the error register are not parameters, and the
    EMCY producer's errors stay active, so 0x1001 keeps saying so until the error is reset."""
    b = Bench()
    try:
        device = b.app.device
        device.od.set(0x1018, 4, SERIAL)  # what an application writes at boot
        device.emcy.signal(0x2310, ERROR_REGISTER_CURRENT)
        b.kernel.run_for(0.003)
        b.nmt(0x82)
        assert u32(b.upload(0x1018, 4)) == SERIAL
        assert b.upload(0x1001, 0)[4] == ERROR_REGISTER_CURRENT | 0x01
        since = b.kernel.now_s
        device.emcy.clear_all()
        b.kernel.run_for(0.003)
        assert emcys(b, since) == [(0x0000, 0)]
        assert b.upload(0x1001, 0)[4] == 0
    finally:
        b.close()


def test_a_sync_of_the_wrong_length_raises_emcy_8240_and_the_next_good_one_resets_it(bench):
    """CiA 301 7.2.5: with 0x1019 = 0 a SYNC carries no data; one of another length is not
    processed and is reported with EMCY 0x8240 (unexpected SYNC data length)."""
    bench.nmt(0x01)
    since = bench.kernel.now_s
    sync(bench, b"\x01")
    assert bench.from_node(cob_id.TPDO1_BASE, since) == []  # not processed
    sync(bench)
    assert len(bench.from_node(cob_id.TPDO1_BASE, since)) == 1
    assert emcys(bench, since) == [(0x8240, 0x11), (0x0000, 0)]


def test_with_a_counter_overflow_value_the_sync_carries_its_counter(bench):
    """CiA 301 7.2.5: 0x1019 above 0: every SYNC carries a 1-byte counter; a SYNC without it is
    now the one of the wrong length."""
    assert bench.download(0x1019, 0, b"\x05")[0] == 0x60
    bench.nmt(0x01)
    since = bench.kernel.now_s
    sync(bench, b"\x01")
    sync(bench)
    assert len(bench.from_node(cob_id.TPDO1_BASE, since)) == 1
    assert emcys(bench, since) == [(0x8240, 0x11)]


def test_a_missing_sync_raises_emcy_8100_after_one_and_a_half_cycle_periods(bench):
    """0x1006 communication cycle period (us): no SYNC for 1.5 periods is a SYNC time-out."""
    bench.download(0x1006, 0, struct.pack("<I", 5000))
    bench.nmt(0x01)
    sync(bench)
    last_sync_s = bench.kernel.now_s - 0.003
    bench.kernel.run_for(0.02)
    frames = bench.from_node(cob_id.EMCY_BASE)
    assert [struct.unpack_from("<H", m.data)[0] for m in frames] == [0x8100]
    # 1.5 periods after the SYNC was taken (one 1 ms poll after it arrived), plus a poll
    assert 0.0075 < frames[0].timestamp - last_sync_s < 0.0075 + 0.0025
    since = bench.kernel.now_s
    sync(bench)
    assert emcys(bench, since) == [(0x0000, 0)]


def test_rpdo_length_errors_raise_8210_or_8220_and_the_next_good_rpdo_resets_them(bench):
    """CiA 301 7.2.2.2: a PDO shorter than its mapping is not processed (EMCY 0x8210), a longer
    one is processed from its first bytes (EMCY 0x8220); the next correct PDO resets the error
    (EMCY 0x0000 when no error is left)."""
    bench.nmt(0x01)
    od = bench.app.device.od
    rpdo1 = cob_id.RPDO1_BASE + NODE
    for data in (b"\x0f\x00", struct.pack("<Hh", 0x06, 0), struct.pack("<Hh2x", 0x07, 5)):
        bench.send(rpdo1, data)
        bench.kernel.run_for(0.002)
        sync(bench)
    assert (od.get(0x6040), od.get(0x6071)) == (0x07, 5)  # the long one, from its first bytes
    bench.send(rpdo1, struct.pack("<Hh", 0x0F, 6))
    bench.kernel.run_for(0.002)
    bench.send(rpdo1, b"\x0f")  # short twice: one EMCY, two refusals
    bench.kernel.run_for(0.002)
    bench.send(rpdo1, b"\x0f")
    bench.kernel.run_for(0.002)
    assert emcys(bench) == [
        (0x8210, 0x11),
        (0x0000, 0),
        (0x8220, 0x11),
        (0x0000, 0),
        (0x8210, 0x11),
    ]
    assert bench.app.device.rejected_frames == 4


def remote(bench: Bench, arbitration_id: int = TPDO1) -> list[can.Message]:
    since = bench.kernel.now_s
    bench.send(arbitration_id, b"", is_remote_frame=True, dlc=6)
    bench.kernel.run_for(0.003)
    return bench.from_node(cob_id.TPDO1_BASE, since)


def test_a_tpdo_whose_cob_id_allows_rtr_answers_a_remote_frame(bench):
    """CiA 301 7.2.2: bit 30 of the COB-ID clear means remote requests are allowed."""
    assert remote(bench) == []  # PDOs only in OPERATIONAL
    bench.nmt(0x01)
    sync(bench)  # the application publishes its values at SYNC
    answer = remote(bench)
    assert [struct.unpack("<Hhi", m.data) for m in answer] == [(0x0237, -12, -123456)]
    assert bench.download(0x1800, 1, struct.pack("<I", 0xC0000000 | TPDO1))[0] == 0x60
    assert bench.download(0x1800, 1, struct.pack("<I", 0x40000000 | TPDO1))[0] == 0x60
    assert remote(bench) == []  # RTR not allowed any more: not answered
    assert bench.app.device.rejected_frames >= 1


def test_type_252_is_sampled_at_sync_and_sent_on_rtr_253_on_rtr_only(bench):
    """CiA 301 table 71: 252 synchronous RTR-only (data of the last SYNC), 253 asynchronous
    RTR-only; neither is sent at a SYNC by itself."""
    bench.download(0x1800, 2, bytes([252]))
    bench.nmt(0x01)
    since = bench.kernel.now_s
    sync(bench)
    assert bench.from_node(cob_id.TPDO1_BASE, since) == []
    bench.app.device.od.set(0x6041, 0, 0x1111)  # changed after the SYNC: not in the answer
    assert [struct.unpack("<H4x", m.data[:6])[0] for m in remote(bench)] == [0x0237]
    assert remote(bench) == []  # one answer per SYNC sample
    bench.nmt(0x80)
    bench.download(0x1800, 2, bytes([253]))
    bench.nmt(0x01)
    sync(bench)
    assert [struct.unpack("<H4x", m.data[:6])[0] for m in remote(bench)] == [0x0237]


def test_type_0_goes_at_the_first_sync_after_an_application_event(bench):
    """CiA 301 table 71: 0 acyclic synchronous."""
    bench.download(0x1800, 2, bytes([0]))
    bench.nmt(0x01)
    since = bench.kernel.now_s
    sync(bench)
    assert bench.from_node(cob_id.TPDO1_BASE, since) == []
    bench.app.device.tpdos[0].trigger()
    sync(bench)
    sync(bench)
    assert len(bench.from_node(cob_id.TPDO1_BASE, since)) == 1


def test_type_254_follows_its_event_timer_and_never_beats_its_inhibit_time(bench):
    """CiA 301 7.2.2: event-driven TPDOs leave when the event timer (sub 5, ms) elapses or the
    application signals an event, never sooner than the inhibit time (sub 3, 100 us) after the
    previous one."""
    bench.download(0x1800, 2, bytes([254]))
    bench.download(0x1800, 5, struct.pack("<H", 10))
    bench.nmt(0x01)
    since = bench.kernel.now_s
    bench.kernel.run_for(0.1)
    times = [m.timestamp for m in bench.from_node(cob_id.TPDO1_BASE, since)]
    assert len(times) == pytest.approx(10, abs=1)
    assert all(
        b - a == pytest.approx(0.010, abs=0.0011) for a, b in zip(times, times[1:], strict=False)
    )
    bench.nmt(0x80)
    bench.download(0x1800, 3, struct.pack("<H", 300))  # 30 ms
    bench.nmt(0x01)
    since = bench.kernel.now_s
    for _ in range(20):
        bench.app.device.tpdos[0].trigger()
        bench.kernel.run_for(0.005)
    times = [m.timestamp for m in bench.from_node(cob_id.TPDO1_BASE, since)]
    assert len(times) == pytest.approx(4, abs=1)
    assert all(b - a >= 0.030 - 1e-6 for a, b in zip(times, times[1:], strict=False))


def test_transmission_types_241_to_251_are_refused(bench):
    answer = bench.download(0x1800, 2, bytes([245]))
    assert answer[0] == 0x80
    assert bench.download(0x1400, 2, bytes([252]))[0] == 0x80  # RTR types are TPDO types


@pytest.mark.parametrize(
    ("behaviour", "state"),
    [(0, NmtState.PRE_OPERATIONAL), (1, NmtState.OPERATIONAL), (2, NmtState.STOPPED)],
)
def test_a_lost_heartbeat_does_what_0x1029_says(bench, behaviour, state):
    """CiA 301 7.5.2.32: 0x1029 sub 1, communication error: 0 pre-operational, 1 no change,
    2 stopped (for a node in OPERATIONAL)."""
    bench.download(0x1029, 1, bytes([behaviour]))
    bench.nmt(0x01)
    beat = can.Message(
        arbitration_id=cob_id.HEARTBEAT_BASE + MASTER, data=[5], is_extended_id=False
    )
    bench.master.send(beat)
    bench.kernel.run_for(0.3)
    assert len(bench.app.lost) == 1
    assert bench.app.device.nmt.state is state
