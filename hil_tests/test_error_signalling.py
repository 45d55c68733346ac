"""ISO 11898-1 error signalling on the wire: acknowledgement, error flags and their
superposition, passive flags, delimiter, intermission, suspend transmission, the counters' rules.

Rule numbers are those of the fault confinement rules in Bosch's CAN 2.0 specification, section
8, which ISO 11898-1 took over; where a test checks the frame format, the rule is stated in
words in its docstring.
"""

import can
import pytest

from canbench.plant.can.bitstream import frame_bits, stuffed_region
from canbench.plant.can.controller import CanController, ListenOnlyError
from canbench.plant.can.error_signalling import Participant, layout_of, signal
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.can.faults import FaultKind, FrameFault
from canbench.plant.can.message import frame_of
from canbench.plant.can.stats import BusStatistics
from canbench.plant.can.wire import CanWire, WireEventKind
from canbench.plant.kernel import Kernel
from canbench.pytest_plugin import expect_frame
from canbench.tools.recorder import WireRecorder
from canbench.tools.replay import LogReplayer
from canbench.tools.runner import RunOptions, run_scenario

BITRATE = 1_000_000  # one bit is 1000 ns
BIT_NS = 1000
FRAME = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)


def make_wire(*names, **kwargs):
    kernel = Kernel(seed=5)
    wire = CanWire(kernel, bitrate_bps=BITRATE)
    nodes = {n: wire.attach(CanController(n, **kwargs)) for n in names}
    return kernel, wire, nodes


def events(wire):
    seen = []
    wire.add_tap(seen.append)
    return seen


def region_bits(msg):
    return len(stuffed_region(msg.arbitration_id, bytes(msg.data))[0])


# -- acknowledgement ----------------------------------------------------------------------------
def test_a_lone_sender_goes_error_passive_at_the_16th_attempt_and_never_counts_the_frame():
    """Nobody acknowledges, so every attempt is an ACK error: TEC +8 an attempt (rule 3), 128
    (error-passive) after the 16th; then no more, since an error-passive transmitter's ACK error
    with no dominant bit during its passive flag leaves TEC alone (rule 3, exception 1)."""
    kernel, wire, nodes = make_wire("a")
    seen = events(wire)
    nodes["a"].send(FRAME)
    kernel.run_for(0.005)
    errors = [e for e in seen if e.kind is WireEventKind.ERROR]
    assert len(errors) == len(seen) > 40  # resending all along
    tec_after = [e.msg.data[6] for e in errors]  # SocketCAN's error frame carries the TEC
    assert tec_after[:16] == [8 * n for n in range(1, 17)]
    assert set(tec_after[16:]) == {128}
    assert nodes["a"].state is ErrorState.ERROR_PASSIVE
    assert nodes["a"].frames_sent == 0 and wire.frames == 0
    # the ACK error: the transmitter sends its flag from the bit after the ACK slot
    first = errors[0]
    assert first.msg.arbitration_id & 0x20  # CAN_ERR_ACK
    assert first.flag_ns - first.start_ns == (region_bits(FRAME) + 2) * BIT_NS
    assert [e.flag_dominant_bits for e in errors[15:17]] == [6, 0]  # then passive flags


def test_a_lone_senders_frame_is_delivered_at_its_first_attempt_after_a_receiver_joins():
    kernel, wire, nodes = make_wire("a")
    seen = events(wire)
    nodes["a"].send(FRAME)
    kernel.run_for(0.0031)
    receiver = wire.attach(CanController("b"))
    got = []
    receiver.add_rx_handler(got.append)
    joined_ns = kernel.now_ns
    kernel.run_for(0.001)
    frames = [e for e in seen if e.kind is WireEventKind.FRAME]
    assert len(frames) == 1 and len(got) == 1
    attempts_after_join = [e for e in seen if e.start_ns >= joined_ns]
    assert attempts_after_join[0] is frames[0]  # the first attempt that starts after it
    assert nodes["a"].frames_sent == 1 and nodes["a"].tec == 127  # one success: TEC - 1


def test_a_listen_only_node_does_not_acknowledge_and_cannot_send():
    kernel, wire, nodes = make_wire("a")
    monitor = wire.attach(CanController("monitor", listen_only=True))
    nodes["a"].send(FRAME)
    kernel.run_for(0.003)
    assert nodes["a"].state is ErrorState.ERROR_PASSIVE and monitor.frames_received == 0
    with pytest.raises(ListenOnlyError):
        monitor.send(FRAME)


def test_a_recorder_acknowledges_unless_listen_only(tmp_path):
    for listen_only, delivered in ((False, True), (True, False)):
        kernel, wire, nodes = make_wire("a")
        recorder = WireRecorder(wire, tmp_path / f"{listen_only}.log", listen_only=listen_only)
        nodes["a"].send(FRAME)
        kernel.run_for(0.003)
        recorder.close()
        assert (nodes["a"].frames_sent == 1) is delivered
        assert (recorder.frames_written == 1) is delivered


def test_a_replay_onto_an_empty_wire_still_delivers_unless_listen_only(tmp_path):
    log = tmp_path / "in.log"
    kernel, wire, nodes = make_wire("a", "b")
    with WireRecorder(wire, log):
        for i in range(5):
            nodes["a"].send(can.Message(arbitration_id=0x100 + i, is_extended_id=False))
        kernel.run_for(0.01)
    for listen_only, delivered in ((False, 5), (True, 0)):
        kernel = Kernel(seed=1)
        wire = CanWire(kernel, bitrate_bps=BITRATE)
        replayer = LogReplayer(wire, log, spacing="fast", listen_only=listen_only)
        report = replayer.start()
        kernel.run_for(0.01)
        assert wire.frames == report.frames_delivered == delivered


def test_expect_frame_acknowledges_a_lone_node_unless_listen_only():
    kernel, wire, nodes = make_wire("a")
    nodes["a"].send(FRAME)
    with pytest.raises(AssertionError, match="no frame 0x123"):
        expect_frame(wire, 0x123, within_s=0.002, listen_only=True)
    assert nodes["a"].state is ErrorState.ERROR_PASSIVE
    assert expect_frame(wire, 0x123, within_s=0.001).data == FRAME.data


# -- retransmission timing ----------------------------------------------------------------------
def test_retransmission_starts_3_bits_after_the_delimiter_or_11_when_error_passive():
    """After an error frame the bus needs the 3-bit intermission before any frame starts; an
    error-passive transmitter waits 8 bits more (suspend transmission) before sending again."""
    kernel, wire, nodes = make_wire("a")
    seen = events(wire)
    nodes["a"].send(FRAME)
    kernel.run_for(0.004)
    pairs = zip(seen, seen[1:], strict=False)
    gaps = [(later.start_ns - earlier.end_ns) // BIT_NS for earlier, later in pairs]
    assert gaps[:15] == [3] * 15  # error-active after attempts 1..15
    assert set(gaps[15:]) == {3 + 8}  # error-passive from the 16th on


def test_an_error_passive_sender_yields_to_a_frame_started_during_its_suspension():
    """Suspend transmission: another node may start during the 8 bits, and wins the bus."""
    kernel, wire, nodes = make_wire("a", "b", "c")
    wire.faults.add(FrameFault(FaultKind.CORRUPT, receivers=frozenset({"b"}), max_count=1))
    nodes["a"].counters.tec = 130  # error-passive, as after a run of errors
    seen = events(wire)
    nodes["a"].send(FRAME)
    kernel.run_for(0.00005)  # the corrupted attempt is under way
    nodes["c"].send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
    kernel.run_for(0.001)
    error, first, second = seen[:3]
    assert error.kind is WireEventKind.ERROR
    assert first.sender == "c" and first.start_ns == error.end_ns + 3 * BIT_NS
    assert second.sender == "a"


# -- error flags ----------------------------------------------------------------------------------
def expected_superposed_flag_bits(wire_bits, k):
    """Every node sees bit k inverted; the transmitter flags from k+1 (6 dominant bits). The
    receivers see the flag as a stuff error at the sixth equal bit and flag 6 bits from the next
    bit: 12 - d dominant bits after d dominant bits up to k, or 6 when bit k itself made six
    equal bits (every node then flags at once)."""
    seen = wire_bits[:k] + ("1" if wire_bits[k] == "0" else "0")
    last = seen[-1]
    run = len(seen) - len(seen.rstrip(last))
    if run >= 6:
        return 6
    return 12 - run if last == "0" else 12


@pytest.mark.parametrize(
    "msg",
    [
        FRAME,
        can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=b"\xff" * 8, is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"\x55\xaa\x0f", is_extended_id=True),
    ],
)
def test_superposed_error_flags_last_6_to_12_dominant_bits(msg):
    """ISO 11898-1 error frame: the error flags of several nodes superpose to 6..12 dominant
    bits, followed by the 8-bit error delimiter."""
    layout = layout_of(frame_of(msg))
    stream = layout.stream
    lengths = set()
    for k in range(len(stream) - 6):  # flags that end inside the stuffed region
        nodes = [Participant(False, True) for _ in range(3)]
        outcome = signal(layout, nodes, k, k)
        assert outcome.flag_start == k + 1
        assert outcome.dominant_bits == expected_superposed_flag_bits(stream, k), k
        assert outcome.error_frame_bits == outcome.dominant_bits + 8
        assert [(n.tec_delta, n.rec_delta) for n in nodes] == [(8, 0), (0, 1), (0, 1)]
        lengths.add(outcome.dominant_bits)
    assert min(lengths) >= 6 and max(lengths) == 12


def test_error_passive_nodes_send_passive_flags_that_leave_the_bus_to_the_active_ones():
    """An error-passive node's flag is 6 recessive bits: an active transmitter with only
    error-passive receivers makes a 6-bit dominant flag wherever the error is."""
    layout = layout_of(frame_of(FRAME))
    for k in range(len(layout.stream) - 6):
        nodes = [Participant(False, True), Participant(True, True), Participant(True, True)]
        outcome = signal(layout, nodes, k, k)
        assert outcome.dominant_bits == 6
        assert [n.rec_delta for n in nodes[1:]] == [1, 1]


def test_error_frames_on_the_wire_have_the_signalled_length_and_instant():
    kernel, wire, nodes = make_wire("a", "b", "c")
    wire.faults.add(FrameFault(FaultKind.CORRUPT, max_count=15))  # a stays error-active
    stats = BusStatistics.attach(wire)
    seen = events(wire)
    for i in range(40):
        nodes["a"].send(can.Message(arbitration_id=0x100 + i, data=b"\x5a", is_extended_id=False))
    kernel.run_for(0.05)
    errors = [e for e in seen if e.kind is WireEventKind.ERROR]
    assert len(errors) == stats.error_frames == 15
    for e in errors:
        assert 6 <= e.flag_dominant_bits <= 12
        assert e.error_frame_bits == e.flag_dominant_bits + 8
        assert e.end_ns - e.flag_ns == e.error_frame_bits * BIT_NS
        assert e.msg.timestamp == e.flag_ns / 1e9
    assert sum(stats.error_flag_lengths.values()) == 15
    assert stats.error_frame_bits == sum(e.error_frame_bits for e in errors)
    assert nodes["a"].frames_sent == 40  # the corrupted frame sent again


# -- the counters --------------------------------------------------------------------------------
def test_a_receiver_that_sees_a_dominant_bit_after_its_own_flag_adds_8_to_rec():
    """Rule 2: a receiver that detects a dominant bit as the first bit after sending an error
    flag adds 8 to REC. A disturbance only b sees: b's CRC error flag starts after the ACK
    delimiter, the others see it in EOF as a form error and flag one bit later, so the bit
    after b's flag is dominant: b +1 +8, c +1 (rule 1), a +8 (rule 3)."""
    kernel, wire, nodes = make_wire("a", "b", "c")
    wire.faults.add(FrameFault(FaultKind.CORRUPT, receivers=frozenset({"b"}), max_count=1))
    seen = events(wire)
    nodes["a"].send(FRAME)
    kernel.run_for(0.001)
    error = seen[0]
    assert (nodes["a"].tec, nodes["b"].rec, nodes["c"].rec) == (8 - 1, 9 - 1, 1 - 1)  # then -1
    assert error.flag_ns - error.start_ns == (region_bits(FRAME) + 3) * BIT_NS
    assert error.flag_dominant_bits == 7
    assert nodes["b"].counters.peak_rec == 9 and nodes["c"].counters.peak_rec == 1


def test_an_error_passive_receivers_passive_flag_does_not_destroy_the_frame():
    """15 local disturbances at b (+9 each) make it error-passive; the 16th is signalled with
    a passive flag, which nobody else sees: a and c take the frame, b counts +1 (rule 1).
    Then rule 8: a successful reception sets a REC above 127 to 119..127 (127 here), -1 after."""
    kernel, wire, nodes = make_wire("a", "b", "c")
    wire.faults.add(FrameFault(FaultKind.CORRUPT, receivers=frozenset({"b"}), max_count=16))
    seen = events(wire)
    for i in range(16):
        nodes["a"].send(can.Message(arbitration_id=0x200 + i, is_extended_id=False))
    kernel.run_for(0.005)
    assert nodes["b"].counters.peak_rec == 15 * 9 + 1
    assert len([e for e in seen if e.kind is WireEventKind.ERROR]) == 15
    assert nodes["a"].frames_sent == 16 and nodes["c"].frames_received == 16
    assert nodes["b"].frames_received == 15  # it lost the 16th disturbed copy
    passive_ns, _ = nodes["b"].counters.time_in_states_ns(kernel.now_ns)
    assert passive_ns > 0
    assert nodes["b"].rec == 127 - 14 and nodes["b"].state is ErrorState.ERROR_ACTIVE
    assert nodes["c"].state is ErrorState.ERROR_ACTIVE


# -- a cut cable ---------------------------------------------------------------------------------
def test_a_cut_off_node_climbs_to_error_passive_and_sends_its_stale_frame_on_reconnect():
    kernel, wire, nodes = make_wire("a", "b", "c")
    got = []
    nodes["b"].add_rx_handler(got.append)
    nodes["a"].disconnect()
    stale = can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False)
    nodes["a"].send(stale)
    kernel.run_for(0.004)
    assert nodes["a"].state is ErrorState.ERROR_PASSIVE and nodes["a"].tec == 128
    assert got == [] and wire.frames == 0
    nodes["a"].send(can.Message(arbitration_id=0x182, data=b"\x02", is_extended_id=False))
    nodes["a"].reconnect()
    kernel.run_for(0.001)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x181, b"\x01"), (0x182, b"\x02")]
    assert nodes["a"].tec == 126
    passive_ns, _ = nodes["a"].counters.time_in_states_ns(kernel.now_ns)
    assert 0 < passive_ns < 4_000_000


# -- CAN FD boundary ---------------------------------------------------------------------------
def destuffed_count(bits):
    """Dynamic stuff bits in a stuffed sequence: the bit after five equal bits is one."""
    count, run, last, i = 0, 0, "", 0
    while i < len(bits):
        bit = bits[i]
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5 and i + 1 < len(bits):
            count += 1
            i += 1
            last, run = bits[i], 1
        i += 1
    return count


@pytest.mark.parametrize("brs", [False, True])
def test_the_fd_fixed_stuff_bit_takes_the_place_of_a_dynamic_one_at_the_crc_field(brs):
    """CAN FD (ISO 11898-1:2015, as the CTU CAN FD core implements it): when the data field
    ends in five equal bits, the fixed stuff bit that opens the CRC field is the only bit
    inserted, and the stuff count does not count a dynamic bit there."""
    found = 0
    for last_byte in range(256):
        data = bytes([0xA5, last_byte])
        stream, dynamic_end, fixed = stuffed_region(0x123, data, is_fd=True, bitrate_switch=brs)
        unstuffed_tail = format(last_byte, "08b")
        run = len(unstuffed_tail) - len(unstuffed_tail.rstrip(unstuffed_tail[-1]))
        dynamic = destuffed_count(stream[:dynamic_end])
        bits = frame_bits(0x123, data, is_fd=True, bitrate_switch=brs)
        assert bits.stuff_bits == dynamic
        assert fixed[0] == dynamic_end and stream[dynamic_end] != stream[dynamic_end - 1]
        assert len(stream) - dynamic_end == 4 + 17 + 6  # stuff count, CRC-17, fixed stuff bits
        gray = (0, 1, 3, 2, 6, 7, 5, 4)[dynamic % 8]
        assert stream[dynamic_end + 1 : dynamic_end + 4] == format(gray, "03b")
        if run >= 4 and stream[dynamic_end - 5 : dynamic_end] in ("00000", "11111"):
            found += 1  # a stuff bit was due right after the data: only the fixed one is there
            assert stream[dynamic_end - 1] != stream[dynamic_end]
    assert found > 0


# -- the summary -------------------------------------------------------------------------------
def test_the_summary_reports_each_nodes_peak_counters_and_time_passive_and_bus_off():
    summary = run_scenario(
        RunOptions(
            "demo",
            duration_s=1.0,
            faults=("disconnect:responder@0.2:for=0.3", "bus-off:responder@0.7"),
        )
    )
    nodes = summary["bus"]["nodes"]["can0"]
    sensor, responder = nodes["sensor"], nodes["responder"]
    # alone from 0.2 s (passive after 16 attempts) and again while the responder is bus-off,
    # then passive until enough successes (-1 each, 100 a second) bring TEC under 128
    assert sensor["peak_tec"] > 128 and sensor["bus_off_s"] == 0
    assert 0.3 < sensor["error_passive_s"] < 0.4
    # 128 x 11 recessive bits, counted while the sensor, alone, resends: about two sequences
    # in the recessive run that ends each of its passive ACK-error attempts
    recovery_s = 128 * 11 / summary["bus"]["bitrate_bps"]
    assert responder["peak_tec"] == 256
    assert 3 * recovery_s < responder["bus_off_s"] < 6 * recovery_s
