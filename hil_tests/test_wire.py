"""The simulated wire: timing, arbitration, filters, bus load, fault confinement."""

import can
import pytest

from canbench.plant.can.bitstream import frame_bits
from canbench.plant.can.controller import AcceptanceFilter, CanController
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.can.faults import FaultKind, FrameFault, FrameSelector
from canbench.plant.can.message import as_message
from canbench.plant.can.stats import BusStatistics
from canbench.plant.can.wire import CanWire
from canbench.plant.kernel import Kernel

BITRATE = 1_000_000


def make_wire(*names, bitrate=BITRATE, **controller_kwargs):
    kernel = Kernel(seed=3)
    wire = CanWire(kernel, bitrate_bps=bitrate)
    nodes = {n: wire.attach(CanController(n, **controller_kwargs)) for n in names}
    return kernel, wire, nodes


def collect(controller):
    frames = []
    controller.add_rx_handler(frames.append)
    return frames


def msg(can_id, data=b"", **kwargs):
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kwargs)


def test_a_frame_arrives_at_its_end_of_frame():
    kernel, wire, nodes = make_wire("a", "b")
    got = collect(nodes["b"])
    frame = msg(0x123, bytes(range(8)))
    nodes["a"].send(frame)
    kernel.run_for(0.001)
    bits = frame_bits(0x123, bytes(range(8)))
    # delivered at the end of frame, 3 bits of intermission before the bus is idle
    assert got[0].timestamp == pytest.approx((bits.total_bits - 3) * 1e-6)
    assert got[0].data == frame.data and got[0].is_rx


def test_simultaneous_frames_go_lowest_identifier_first():
    kernel, wire, nodes = make_wire("a", "b", "c", "d", "listener")
    got = collect(nodes["listener"])
    nodes["a"].send(msg(0x300))
    nodes["b"].send(msg(0x100))
    nodes["c"].send(can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True))
    nodes["d"].send(can.Message(arbitration_id=0x100 << 18, is_extended_id=True))
    kernel.run_for(0.01)
    order = [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in got]
    assert order == [
        (0x100, False, False),  # data beats remote with the same id
        (0x100, False, True),  # standard beats extended with the same base id
        (0x100 << 18, True, False),
        (0x300, False, False),
    ]


def test_mailboxes_send_by_priority_within_a_node():
    kernel, wire, nodes = make_wire("a", "b")
    got = collect(nodes["b"])
    for can_id in (0x500, 0x400, 0x300):
        nodes["a"].send(msg(can_id))
    kernel.run_for(0.01)
    assert [m.arbitration_id for m in got] == [0x300, 0x400, 0x500]


def test_fifo_mailbox_order_keeps_queueing_order():
    kernel, wire, nodes = make_wire("a", "b", mailbox_order="fifo")
    got = collect(nodes["b"])
    for can_id in (0x500, 0x400, 0x300):
        nodes["a"].send(msg(can_id))
    kernel.run_for(0.01)
    assert [m.arbitration_id for m in got] == [0x500, 0x400, 0x300]


@pytest.mark.parametrize(
    "frame",
    [
        msg(0x123, bytes(range(8))),
        can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True),
        msg(0x321, is_remote_frame=True, dlc=4),
        msg(0x042, bytes(12), is_fd=True, bitrate_switch=True, error_state_indicator=True),
    ],
    ids=["data", "extended", "remote", "fd"],
)
def test_a_received_frame_is_the_message_python_can_would_build(frame):
    kernel, wire, nodes = make_wire("a", "b")
    got = collect(nodes["b"])
    nodes["a"].send(frame)
    kernel.run_for(0.001)
    (received,) = got  # the controller's Frame; a python-can bus gets it as a Message
    message = as_message(received)
    expected = can.Message(
        timestamp=received.timestamp,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        channel=wire.name,
        dlc=frame.dlc,
        data=frame.data,
        is_fd=frame.is_fd,
        is_rx=True,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
    )
    fields = [name for name in can.Message.__slots__ if name != "__weakref__"]
    want = {f: getattr(expected, f) for f in fields}
    assert {f: getattr(received, f) for f in fields} == want
    assert {f: getattr(message, f) for f in fields} == want
    assert type(message.data) is bytearray and message.data is not frame.data


def test_acceptance_filters_use_socketcan_id_and_mask():
    kernel, wire, nodes = make_wire("a", "b")
    nodes["b"].set_filters([AcceptanceFilter(0x180, 0x780)])  # 0x180..0x1FF
    got = collect(nodes["b"])
    for can_id in (0x17F, 0x180, 0x1A5, 0x1FF, 0x200):
        nodes["a"].send(msg(can_id))
    kernel.run_for(0.01)
    assert [m.arbitration_id for m in got] == [0x180, 0x1A5, 0x1FF]
    assert nodes["b"].frames_filtered == 2


def test_bus_load_of_a_known_periodic_pattern():
    kernel, wire, nodes = make_wire("a", "b", bitrate=500_000)
    stats = BusStatistics.attach(wire, window_s=0.1)
    frame = msg(0x7E0, bytes([0x55] * 8))
    bits = frame_bits(0x7E0, frame.data).total_bits
    kernel.every(0.001, lambda: nodes["a"].send(frame))
    kernel.run_for(1.0)
    expected = bits / 500_000 / 0.001  # bits per period over bits available per period
    assert stats.mean_load(kernel.now_ns) == pytest.approx(expected, rel=0.01)
    assert stats.peak_load == pytest.approx(expected, rel=0.01)


def test_a_saturated_bus_reports_full_load_and_growing_latency():
    kernel, wire, nodes = make_wire("a", "b", bitrate=125_000)
    stats = BusStatistics.attach(wire)
    frame = msg(0x100, bytes(8))
    kernel.every(0.0005, lambda: nodes["a"].send(frame))  # 2000 frames/s > 125k/125 bits
    kernel.run_for(0.3)
    assert stats.peak_load > 0.99
    latency = stats.latency[0x100]
    assert latency.max_ns > 10 * latency.min_ns


def test_corrupted_frames_raise_error_counters_and_are_retransmitted():
    kernel, wire, nodes = make_wire("tx", "rx")
    got = collect(nodes["rx"])
    wire.faults.add(FrameFault(FaultKind.CORRUPT, FrameSelector(can_ids=frozenset({0x10}))))
    nodes["tx"].send(msg(0x10, b"\x01"))
    kernel.run_for(0.0005)
    assert got == []
    assert wire.error_frames > 0
    assert nodes["tx"].tec == 8 * wire.error_frames
    assert nodes["rx"].rec == wire.error_frames


def test_error_passive_then_bus_off_then_recovery_after_128_times_11_bits():
    kernel, wire, nodes = make_wire("tx", "rx")
    fault = wire.faults.add(FrameFault(FaultKind.CORRUPT, FrameSelector(sender="tx")))
    states = []
    nodes["tx"].send(msg(0x10, b"\x01"))
    while nodes["tx"].state is not ErrorState.BUS_OFF and kernel.now_s < 0.01:
        kernel.run_for(0.00002)
        states.append(nodes["tx"].state)
    assert ErrorState.ERROR_PASSIVE in states
    assert states[-1] is ErrorState.BUS_OFF
    assert wire.error_frames == 32  # 32 x 8 = 256 > 255
    assert nodes["rx"].state is ErrorState.ERROR_ACTIVE  # REC rose by 1 per error only
    wire.faults.remove(fault)
    off_at = kernel.now_ns
    assert kernel.run_until(lambda: nodes["tx"].state is not ErrorState.BUS_OFF, timeout_s=0.01)
    assert kernel.now_ns - off_at <= 128 * 11 * 1000
    got = collect(nodes["rx"])
    kernel.run_for(0.001)
    assert len(got) == 1  # the frame still pending goes out after recovery


def test_forced_bus_off_node_neither_sends_nor_receives_until_recovered():
    kernel, wire, nodes = make_wire("a", "b", "c")  # c acknowledges while b is bus-off
    got_b = collect(nodes["b"])
    nodes["b"].force_bus_off()
    nodes["a"].send(msg(0x1))
    kernel.run_for(0.0002)
    assert got_b == [] and nodes["b"].state is ErrorState.BUS_OFF
    kernel.run_for(0.002)  # 128 x 11 bits at 1 Mbit/s = 1.408 ms of bus time
    assert nodes["b"].state is ErrorState.ERROR_ACTIVE


def test_dropped_frames_are_lost_only_for_the_chosen_receivers():
    kernel, wire, nodes = make_wire("a", "b", "c")
    got_b, got_c = collect(nodes["b"]), collect(nodes["c"])
    wire.faults.add(FrameFault(FaultKind.DROP, receivers=frozenset({"b"})))
    nodes["a"].send(msg(0x42))
    kernel.run_for(0.001)
    assert got_b == [] and len(got_c) == 1
    assert wire.frames == 1 and wire.error_frames == 0


def test_delayed_frames_arrive_late_by_the_delay():
    kernel, wire, nodes = make_wire("a", "b")
    got = collect(nodes["b"])
    wire.faults.add(FrameFault(FaultKind.DELAY, delay_s=0.005))
    nodes["a"].send(msg(0x42))
    kernel.run_for(0.01)
    assert got[0].timestamp == pytest.approx(0.005 + (frame_bits(0x42, b"").total_bits - 3) * 1e-6)


def test_a_disconnected_node_misses_traffic_and_sends_after_reconnecting():
    kernel, wire, nodes = make_wire("a", "b")
    got_a, got_b = collect(nodes["a"]), collect(nodes["b"])
    nodes["b"].disconnect()
    nodes["a"].send(msg(0x1))
    nodes["b"].send(msg(0x2))
    kernel.run_for(0.001)
    assert got_b == [] and got_a == []
    nodes["b"].reconnect()
    kernel.run_for(0.001)
    assert [m.arbitration_id for m in got_a] == [0x2]


@pytest.mark.parametrize(
    "bad",
    [
        dict(arbitration_id=0x800, is_extended_id=False),
        dict(arbitration_id=0x2000_0000, is_extended_id=True),
        dict(arbitration_id=0x1, is_extended_id=False, data=bytes(9), check=False),
        dict(arbitration_id=0x1, is_fd=True, is_remote_frame=True, check=False),
    ],
)
def test_malformed_frames_are_refused_with_a_clear_error(bad):
    kernel, wire, nodes = make_wire("a")
    with pytest.raises(ValueError):
        nodes["a"].send(can.Message(**bad))
    assert nodes["a"].pending == 0
