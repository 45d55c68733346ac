"""The `canbench` python-can interface, used exactly as python-can users use any bus."""

import can
import cantools
import pytest

from canbench.busdrivers.interface import CanbenchBus, InvalidFrameError
from canbench.busdrivers.registry import use_world
from canbench.plant.world import World


@pytest.fixture
def world():
    world = World(seed=11)
    with use_world(world):
        yield world


def open_bus(**kwargs):
    return can.Bus(interface="canbench", channel="can0", bitrate=500_000, **kwargs)


def test_the_entry_point_makes_a_canbench_bus(world):
    with open_bus() as bus:
        assert isinstance(bus, CanbenchBus)
        assert bus.wire is world.wires["can0"]


def test_send_and_recv_in_virtual_time(world):
    with open_bus() as a, open_bus() as b:
        a.send(can.Message(arbitration_id=0x123, data=b"\x11\x22", is_extended_id=False))
        got = b.recv(timeout=1.0)
        assert got.arbitration_id == 0x123 and bytes(got.data) == b"\x11\x22"
        assert 0 < got.timestamp < 0.001  # one frame at 500 kbit/s: ~100 us, not wall time
        assert b.recv(timeout=0.25) is None
        assert world.kernel.now_s == pytest.approx(0.25, abs=0.001)


def test_recv_timeout_zero_never_advances_time(world):
    with open_bus() as a:
        before = world.kernel.now_ns
        assert a.recv(timeout=0) is None
        assert world.kernel.now_ns == before


def test_receive_own_messages(world):
    with open_bus(receive_own_messages=True) as a, open_bus() as b:
        a.send(can.Message(arbitration_id=0x1, is_extended_id=False))
        own = a.recv(0.01)
        assert own is not None and not own.is_rx
        assert b.recv(0.01).is_rx


def test_filters_are_applied_by_the_controller(world):
    filters = [{"can_id": 0x200, "can_mask": 0x7F0, "extended": False}]
    with open_bus() as a, open_bus(can_filters=filters) as b:
        for can_id in (0x1FF, 0x205, 0x210):
            a.send(can.Message(arbitration_id=can_id, is_extended_id=False))
        assert b.recv(0.01).arbitration_id == 0x205
        assert b.recv(0.01) is None


def test_send_periodic_runs_on_the_virtual_clock(world):
    with open_bus() as a, open_bus() as b:
        msg = can.Message(arbitration_id=0x42, data=b"\x00", is_extended_id=False)
        task = a.send_periodic(msg, period=0.01)
        stamps = [b.recv(1.0).timestamp for _ in range(5)]
        gaps = [round(t1 - t0, 9) for t0, t1 in zip(stamps, stamps[1:], strict=False)]
        assert gaps == [0.01] * 4
        task.modify_data(can.Message(arbitration_id=0x42, data=b"\x07", is_extended_id=False))
        assert b.recv(1.0).data == bytearray(b"\x07")
        task.stop()
        assert b.recv(0.1) is None


def test_send_periodic_with_duration_stops_by_itself(world):
    with open_bus() as a, open_bus() as b:
        a.send_periodic(can.Message(arbitration_id=0x42, is_extended_id=False), 0.01, 0.045)
        count = 0
        while b.recv(0.1) is not None:
            count += 1
        assert count == 5  # t = 0, 10, 20, 30, 40 ms


def test_state_follows_the_controllers_error_state(world):
    with open_bus() as a:
        assert a.state is can.BusState.ACTIVE
        a.controller.force_bus_off()
        assert a.state is can.BusState.ERROR


def test_invalid_frames_get_a_clear_error(world):
    with open_bus() as a:
        with pytest.raises(InvalidFrameError, match="0x800|identifier|id"):
            a.send(can.Message(arbitration_id=0x800, is_extended_id=False))
        with pytest.raises(InvalidFrameError):
            a.send(can.Message(arbitration_id=0x1, is_fd=True, data=bytes(12)))
        # a Message built with check=False can hold anything
        for field, value in (
            ("arbitration_id", "0x123"),
            ("dlc", None),
            ("data", 5.0),
            ("data", None),
        ):
            msg = can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)
            setattr(msg, field, value)
            with pytest.raises(InvalidFrameError, match="can0"):
                a.send(msg)
        assert a.controller.pending == 0


def test_mismatched_bitrate_is_an_initialisation_error(world):
    with open_bus(), pytest.raises(can.CanInitializationError, match="500000"):
        can.Bus(interface="canbench", channel="can0", bitrate=250_000)


def test_shutdown_twice_is_safe_and_a_closed_bus_refuses_work(world):
    bus = open_bus()
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))


def test_notifier_and_buffered_reader_work(world):
    with open_bus() as a, open_bus() as b:
        reader = can.BufferedReader()
        notifier = can.Notifier(b, [reader], timeout=0.05)
        try:
            for i in range(3):
                a.send(can.Message(arbitration_id=0x300 + i, is_extended_id=False))
            got = [reader.get_message(timeout=5.0) for _ in range(3)]
        finally:
            notifier.stop()
        assert [m.arbitration_id for m in got] == [0x300, 0x301, 0x302]


DBC = """VERSION ""
BS_:
BU_: NODE
BO_ 291 Motor: 4 NODE
 SG_ speed_rpm : 0|16@1- (0.5,0) [-16384|16383] "rpm" Vector__XXX
 SG_ enabled : 16|1@1+ (1,0) [0|1] "" Vector__XXX
"""


def test_cantools_encodes_and_decodes_over_the_interface(world):
    db = cantools.database.load_string(DBC, "dbc")
    motor = db.get_message_by_name("Motor")
    with open_bus() as a, open_bus() as b:
        payload = motor.encode({"speed_rpm": -120.5, "enabled": 1})
        a.send(can.Message(arbitration_id=motor.frame_id, data=payload, is_extended_id=False))
        decoded = db.decode_message(b.recv(0.01).arbitration_id, payload)
        assert decoded == {"speed_rpm": -120.5, "enabled": 1}


def test_realtime_mode_paces_the_clock_and_recv_waits_on_the_wall(world):
    with open_bus() as a, open_bus() as b:
        a.send_periodic(can.Message(arbitration_id=0x10, is_extended_id=False), 0.01)
        pacer = world.start_realtime(rate=5.0, duration_s=0.5)
        got = []
        while (msg := b.recv(timeout=0.2)) is not None:
            got.append(msg)
        report = pacer.stop()
        assert report.virtual_s == pytest.approx(0.5)
        assert report.achieved_rate <= 5.0 * 1.1  # never faster than asked
        assert len(got) == 50  # sent at 0, 10, ..., 490 ms; the one sent at 500 ms ends later


def test_can_fd_frames_with_bitrate_switch_are_faster_on_the_wire(world):
    fd_world = World()
    a = CanbenchBus("fd0", world=fd_world, bitrate=500_000, data_bitrate=2_000_000, fd=True)
    b = CanbenchBus("fd0", world=fd_world, fd=True)
    try:
        payload = bytes(range(64))
        a.send(can.Message(arbitration_id=0x10, data=payload, is_fd=True, is_extended_id=False))
        slow = b.recv(0.01)
        start = fd_world.kernel.now_s
        fast_msg = can.Message(
            arbitration_id=0x10, data=payload, is_fd=True, bitrate_switch=True, is_extended_id=False
        )
        a.send(fast_msg)
        fast = b.recv(0.01)
        assert slow.is_fd and bytes(slow.data) == payload and fast.bitrate_switch
        # 64 bytes at 2 Mbit/s in the data phase: well under half the time of 500 kbit/s
        assert fast.timestamp - start < 0.5 * slow.timestamp
    finally:
        a.shutdown()
        b.shutdown()
