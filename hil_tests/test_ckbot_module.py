"""CKBot module firmware conformance on its 250 kbit/s wire: one servo and one wheel module.

The host side speaks raw frames or the CKBot `Cluster`; the plants are stepped by a kernel task
and are only reached by the firmware through its pins.
"""

from __future__ import annotations

import math
import struct
import threading

import can
import canopen
import numpy as np
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.canopen import sdo_abort
from canbench.firmware.ckbot.protocol import (
    COMMAND_BASE,
    EMCY,
    EMCY_BASE,
    HEARTBEAT,
    HEARTBEAT_BASE,
    NMT,
    NMT_ID,
    SDO,
    SDO_ABORT,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    EmcyCode,
    ErrorFlag,
    ModuleMode,
    ModuleType,
    NmtCommand,
    NmtState,
    sdo_download_request,
    sdo_upload_request,
)
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.ckbot.wheel_module import WheelModule, load_wheel_params
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import servo_module_node, wheel_module_node
from canbench.tools.ckbot_cluster import Cluster, SdoAbortError

SERVO_ID, WHEEL_ID = 3, 9
PLANT_DT_S = 0.001


class Rig:
    """A servo module and a wheel module on one wire, a host bus, the plants on a kernel task."""

    def __init__(self, seed: int = 7) -> None:
        self.world = World(seed)
        self.wire = self.world.wire("ckbot", 250_000)
        kernel = self.world.kernel
        self.servo = ServoModule(load_servo_params(), kernel.rng("servo"))
        self.wheel = WheelModule(load_wheel_params(), kernel.rng("wheel"))
        self.external_torque_nm = 0.0
        self.servo_node = servo_module_node(self.world, SERVO_ID, self.servo, channel="ckbot")
        self.wheel_node = wheel_module_node(self.world, WHEEL_ID, self.wheel, channel="ckbot")
        self.duties: list[tuple[float, float, bool]] = []
        kernel.every(PLANT_DT_S, self._step, name="plants", priority=PRIORITY_PLANT)
        self.bus = CanbenchBus("ckbot", world=self.world, node_name="host")
        self.cluster = Cluster(self.bus)

    def _step(self) -> None:
        self.servo.step(PLANT_DT_S, self.external_torque_nm)
        self.wheel.step(PLANT_DT_S)
        c = self.servo.command
        self.duties.append((self.world.kernel.now_s, c.duty, c.enabled))

    @property
    def app(self):
        return self.servo_node.app

    def run(self, seconds: float) -> None:
        self.world.kernel.run_for(seconds)

    def send(self, arbitration_id: int, data: bytes, **kwargs) -> None:
        self.bus.send(
            can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **kwargs)
        )

    def collect(self, seconds: float) -> list[can.Message]:
        kernel = self.world.kernel
        end_ns = kernel.now_ns + round(seconds * 1e9)
        frames = []
        while kernel.now_ns < end_ns:
            msg = self.bus.recv((end_ns - kernel.now_ns) / 1e9)
            if msg is not None:
                frames.append(msg)
                self.cluster.on_message(msg)  # the host keeps hearing what the test reads
        return frames

    def sdo(self, node_id: int, payload: bytes) -> tuple[int, int, int, bytes]:
        """Send one raw SDO request; return the answer (command, index, subindex, data)."""
        self.send(SDO_REQUEST_BASE + node_id, payload)
        for msg in self.collect(0.05):
            if msg.arbitration_id == SDO_RESPONSE_BASE + node_id:
                return SDO.unpack(bytes(msg.data))
        raise AssertionError("no SDO answer within 50 ms")

    def abort_code(self, node_id: int, payload: bytes) -> int:
        command, _index, _subindex, data = self.sdo(node_id, payload)
        assert command == SDO_ABORT
        return int.from_bytes(data, "little")

    def close(self) -> None:
        self.bus.shutdown()
        for node in (self.servo_node, self.wheel_node):
            node.mcu.hold_in_reset()


@pytest.fixture
def rig():
    r = Rig()
    r.cluster.discover(1.1)
    yield r
    r.close()


def angle_deg(module: ServoModule) -> float:
    return math.degrees(module.state.angle_rad)


def test_heartbeat_once_a_second_with_state_and_type():
    r = Rig()
    frames = [m for m in r.collect(5.05) if m.arbitration_id == HEARTBEAT_BASE + SERVO_ID]
    states = [HEARTBEAT.unpack(bytes(m.data)) for m in frames]
    assert states[0] == (NmtState.INITIALISING, ModuleType.SERVO, 0)  # boot-up first
    assert all(s == (NmtState.OPERATIONAL, ModuleType.SERVO, 0) for s in states[1:])
    times = [m.timestamp for m in frames[1:]]
    gaps = np.diff(times)
    assert len(times) == 5  # t = 1 .. 5 s: the first heartbeat one period after the boot-up
    assert times[0] - frames[0].timestamp == pytest.approx(1.0, abs=0.011)
    assert gaps == pytest.approx(1.0, abs=1e-3)
    wheel = [m for m in r.collect(1.0) if m.arbitration_id == HEARTBEAT_BASE + WHEEL_ID]
    assert HEARTBEAT.unpack(bytes(wheel[0].data))[1] == ModuleType.WHEEL
    r.close()


def test_position_command_moves_the_joint_and_the_od_reports_it(rig):
    rig.cluster.set_pos(SERVO_ID, 30.0)
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(30.0, abs=0.5)
    assert rig.cluster.get_pos(SERVO_ID) == pytest.approx(angle_deg(rig.servo), abs=0.4)
    commanded = rig.sdo(SERVO_ID, sdo_upload_request(0x1050))
    assert struct.unpack("<h", commanded[3][:2])[0] == 3000
    rig.cluster.set_pos(SERVO_ID, -60.0)
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(-60.0, abs=0.5)


def test_commands_are_clamped_to_the_position_limits(rig):
    # the host clamps degrees to +-90 before they go on the wire
    rig.cluster.set_pos(SERVO_ID, 123.0)
    sent = [m for m in rig.collect(0.02) if m.arbitration_id == COMMAND_BASE + SERVO_ID]
    assert sent == []  # (a host does not hear its own frames)
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(90.0, abs=0.6)
    # the module clamps to its own limits (objects 0x1055/0x1056)
    rig.sdo(SERVO_ID, sdo_download_request(0x1056, 0, struct.pack("<h", 4500)))
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", 8000))
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(45.0, abs=0.5)
    commanded = rig.sdo(SERVO_ID, sdo_upload_request(0x1050))
    assert struct.unpack("<h", commanded[3][:2])[0] == 4500
    # a lower limit above the upper limit is refused
    code = rig.abort_code(SERVO_ID, sdo_download_request(0x1055, 0, struct.pack("<h", 5000)))
    assert code == sdo_abort.VALUE_TOO_HIGH


def test_slack_leaves_the_joint_backdrivable(rig):
    rig.cluster.set_pos(SERVO_ID, 0.0)
    rig.run(0.5)
    rig.external_torque_nm = 0.3
    rig.run(0.5)
    held_deg = angle_deg(rig.servo)
    assert abs(held_deg) < 2.0  # powered: the loop holds against 0.3 N m
    rig.cluster.go_slack(SERVO_ID)
    rig.run(0.5)
    assert not rig.servo.command.enabled and rig.servo.command.duty == 0.0
    assert rig.app.mode is ModuleMode.SLACK
    assert angle_deg(rig.servo) > 80.0  # unpowered: the load swings it to the stop
    commanded = rig.sdo(SERVO_ID, sdo_upload_request(0x1050))
    assert struct.unpack("<h", commanded[3][:2])[0] == 9001


def test_torque_limit_and_measured_torque(rig):
    rig.cluster.set_pos(SERVO_ID, 0.0)
    rig.external_torque_nm = -0.8
    rig.run(1.0)
    assert abs(angle_deg(rig.servo)) < 5.0
    # the module's current-sense report matches the torque it really gives
    assert rig.cluster.get_torque(SERVO_ID) == pytest.approx(0.8, abs=0.08)
    rig.sdo(SERVO_ID, sdo_download_request(0x1054, 0, struct.pack("<H", 300)))
    rig.run(1.0)
    assert angle_deg(rig.servo) < -80.0  # 0.3 N m cannot hold 0.8 N m: pushed to the stop
    assert rig.servo.state.motor_torque_nm <= 0.3 * 1.1
    assert rig.cluster.get_torque(SERVO_ID) == pytest.approx(0.3, abs=0.05)
    status = rig.sdo(SERVO_ID, sdo_upload_request(0x1070))
    assert status[3][0] & ErrorFlag.TORQUE_LIMIT


def test_object_dictionary_reads_and_writes(rig):
    assert rig.cluster.get_type(SERVO_ID) == "V1.4"
    assert rig.cluster.get_type(WHEEL_ID) == "M1.4"
    assert rig.cluster.sdo_read(SERVO_ID, 0x1017) == struct.pack("<H", 1000)
    rig.cluster.sdo_write(SERVO_ID, 0x1054, 0, struct.pack("<H", 500))
    assert rig.cluster.sdo_read(SERVO_ID, 0x1054) == struct.pack("<H", 500)
    rig.cluster.sdo_write(SERVO_ID, 0x1057, 0, struct.pack("<H", 9000))
    assert rig.app.position.kp_nm_per_rad == pytest.approx(9.0)
    # the heartbeat period follows 0x1017
    rig.cluster.sdo_write(SERVO_ID, 0x1017, 0, struct.pack("<H", 250))
    beats = [m for m in rig.collect(2.0) if m.arbitration_id == HEARTBEAT_BASE + SERVO_ID]
    assert len(beats) == pytest.approx(8, abs=1)
    # status on 0x380 + id at the period written to 0x1802:05
    rig.cluster.set_status_period(SERVO_ID, 20)
    rig.cluster.set_pos(SERVO_ID, 10.0)
    status = [m for m in rig.collect(1.0) if m.arbitration_id == 0x380 + SERVO_ID]
    assert len(status) == pytest.approx(50, abs=1)
    info = rig.cluster.modules[SERVO_ID]
    assert info.position_deg == pytest.approx(10.0, abs=0.5)
    assert info.mode == ModuleMode.POSITION


def test_bad_writes_get_their_abort_codes(rig):
    def abort(payload: bytes) -> int:
        return rig.abort_code(SERVO_ID, payload)

    assert abort(sdo_download_request(0x1051, 0, b"\0\0")) == sdo_abort.WRITE_TO_READ_ONLY
    assert abort(sdo_download_request(0x1054, 0, struct.pack("<H", 0))) == sdo_abort.VALUE_TOO_LOW
    assert abort(sdo_download_request(0x1054, 0, struct.pack("<H", 9999))) == (
        sdo_abort.VALUE_TOO_HIGH
    )
    assert abort(sdo_download_request(0x1050, 0, struct.pack("<h", 9500))) == (
        sdo_abort.VALUE_TOO_HIGH
    )
    assert abort(sdo_download_request(0x1050, 0, b"\x01")) == sdo_abort.DATA_TYPE_LENGTH_MISMATCH
    assert (
        abort(sdo_download_request(0x1060, 0, b"\x02")) == sdo_abort.CANNOT_TRANSFER_DEVICE_STATE
    )  # no motor
    # a segmented download announcing 8 bytes for an int16
    assert abort(SDO.pack(0x21, 0x1050, 0, b"\x08\0\0\0")) == sdo_abort.DATA_TYPE_LENGTH_MISMATCH
    assert abort(SDO.pack(0xE0, 0x1050, 0, b"\0\0\0\0")) == sdo_abort.COMMAND_SPECIFIER_NOT_VALID
    assert rig.abort_code(WHEEL_ID, sdo_download_request(0x1060, 0, b"\x00")) == (
        sdo_abort.CANNOT_TRANSFER_DEVICE_STATE
    )
    assert rig.app.rejected_frames == 8


def test_unknown_index_gets_an_error_reply(rig):
    assert rig.abort_code(SERVO_ID, sdo_upload_request(0x2000)) == sdo_abort.OBJECT_DOES_NOT_EXIST
    assert (
        rig.abort_code(SERVO_ID, sdo_upload_request(0x1000, 1))
        == sdo_abort.SUB_INDEX_DOES_NOT_EXIST
    )
    command, index, subindex, _ = rig.sdo(SERVO_ID, sdo_upload_request(0x6040, 0))
    assert (command, index, subindex) == (SDO_ABORT, 0x6040, 0)
    # a short SDO frame is answered too, with the bytes it had
    rig.send(SDO_REQUEST_BASE + SERVO_ID, b"\x40\x00\x10")
    answers = [m for m in rig.collect(0.05) if m.arbitration_id == SDO_RESPONSE_BASE + SERVO_ID]
    assert SDO.unpack(bytes(answers[0].data))[:3] == (SDO_ABORT, 0x1000, 0)
    with pytest.raises(SdoAbortError, match="object does not exist"):
        rig.cluster.sdo_read(SERVO_ID, 0x2345)


def test_out_of_range_positions_are_clamped_to_9000(rig):
    """CKBot's protocol: a position command is clamped to +-9000 centidegrees (9001 = slack)."""
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", 12000))
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(90.0, abs=0.6)
    commanded = rig.sdo(SERVO_ID, sdo_upload_request(0x1050))
    assert struct.unpack("<h", commanded[3][:2])[0] == 9000
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", -32768))
    rig.run(1.5)
    assert angle_deg(rig.servo) == pytest.approx(-90.0, abs=0.6)
    emcy = [m for m in rig.collect(0.1) if m.arbitration_id == EMCY_BASE + SERVO_ID]
    assert emcy == [] and not rig.app.errors & ErrorFlag.COMMAND_REFUSED


def test_command_length_errors_raise_their_emcy_and_the_next_good_command_resets_it(rig):
    """CiA 301 7.2.2: a PDO shorter than its mapping is not processed (EMCY 0x8210), a longer
    one is processed from its first bytes (EMCY 0x8220); the next PDO of the right length resets
    the error (EMCY 0x0000 once no error is left). A remote frame on it is not ours to answer."""
    rig.cluster.set_pos(SERVO_ID, 20.0)
    rig.run(0.5)
    rig.send(COMMAND_BASE + SERVO_ID, b"\x10")  # one byte
    rig.send(COMMAND_BASE + SERVO_ID, b"", is_remote_frame=True)
    frames = rig.collect(0.5)
    assert angle_deg(rig.servo) == pytest.approx(20.0, abs=0.5)  # the joint did not move
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", 2500))
    rig.run(0.05)
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", 3000) + b"\x00")  # three bytes
    frames += rig.collect(1.0)
    assert angle_deg(rig.servo) == pytest.approx(30.0, abs=0.5)  # used from its first two
    rig.send(COMMAND_BASE + SERVO_ID, struct.pack("<h", 3000))
    frames += rig.collect(0.1)
    emcy = [
        EMCY.unpack(bytes(m.data))[:2] for m in frames if m.arbitration_id == EMCY_BASE + SERVO_ID
    ]
    assert emcy == [
        (EmcyCode.PDO_LENGTH, 0x11),
        (EmcyCode.NO_ERROR, 0),
        (0x8220, 0x11),
        (EmcyCode.NO_ERROR, 0),
    ]
    assert rig.app.rejected_frames == 3  # short, remote, long


@pytest.mark.parametrize(
    ("fault", "flag", "detail"),
    [("open", ErrorFlag.POT_OPEN, 1), ("noisy", ErrorFlag.POT_NOISY, 2)],
)
def test_pot_fault_is_reported_and_never_becomes_torque(rig, fault, flag, detail):
    rig.cluster.set_pos(SERVO_ID, 40.0)
    rig.run(1.0)
    fault_at_s = rig.world.kernel.now_s
    rig.servo.potentiometer.inject_fault(fault)
    frames = rig.collect(1.2)
    emcy = [m for m in frames if m.arbitration_id == EMCY_BASE + SERVO_ID]
    code, register, data = EMCY.unpack(bytes(emcy[0].data))
    assert (code, register, data[0]) == (EmcyCode.SENSOR, 1, detail)
    assert emcy[0].timestamp - fault_at_s < 0.5
    after = [(duty, on) for t, duty, on in rig.duties if t > emcy[0].timestamp]
    assert all(duty == 0.0 and not on for duty, on in after)  # slack, not a wild torque
    # before the EMCY: no reading the monitor distrusts reached the loop; an open wiper gives
    # no torque from the first loop on, a noisy one at most one loop within the torque limit
    loop_s = rig.app.params.module.loop_period_s
    powered = [d for t, d, on in rig.duties if t > fault_at_s + loop_s and on]
    limit_duty = rig.app.position.torque_limit_nm / rig.app.params.servo.stall_torque_nm
    if fault == "open":
        assert powered == []
    else:
        assert len(powered) * PLANT_DT_S <= loop_s + 1e-9
        assert max((abs(d) for d in powered), default=0.0) <= limit_duty + 1e-3
    beats = [m for m in frames if m.arbitration_id == HEARTBEAT_BASE + SERVO_ID]
    assert HEARTBEAT.unpack(bytes(beats[-1].data))[2] & flag
    # a position command is not obeyed without a pot; the angle is not invented
    rig.cluster.set_pos(SERVO_ID, -40.0)
    rig.run(0.5)
    assert not rig.servo.command.enabled
    with pytest.raises(SdoAbortError, match="present device state"):
        rig.cluster.get_pos(SERVO_ID)
    # repaired and cleared: the module works again and says so
    rig.servo.potentiometer.remove_fault(fault)
    rig.cluster.sdo_write(SERVO_ID, 0x1070, 0, b"\x00")
    rig.run(0.05)
    codes = [code for _t, code, _detail in rig.cluster.modules[SERVO_ID].emcy]
    assert codes == [EmcyCode.SENSOR, EmcyCode.NO_ERROR]  # the host heard both
    rig.cluster.set_pos(SERVO_ID, -40.0)
    rig.run(1.0)
    assert angle_deg(rig.servo) == pytest.approx(-40.0, abs=0.6)


def test_wheel_module_motor_mode_speed_is_rpm_times_45(rig):
    rig.cluster.set_speed(WHEEL_ID, 60.0)
    rig.run(1.0)
    assert rig.wheel.state.speed_rad_s == pytest.approx(2 * math.pi, rel=0.01)
    measured = struct.unpack("<h", rig.cluster.sdo_read(WHEEL_ID, 0x1062))[0]
    assert measured == pytest.approx(60 * 45, rel=0.03)
    rig.cluster.set_speed(WHEEL_ID, -30.0)
    start = rig.wheel.state.angle_rad
    rig.run(2.0)
    assert rig.wheel.state.angle_rad - start == pytest.approx(-2 * math.pi, rel=0.05)  # 1 rev
    rig.send(COMMAND_BASE + WHEEL_ID, struct.pack("<h", 9500))
    emcy = [m for m in rig.collect(0.1) if m.arbitration_id == EMCY_BASE + WHEEL_ID]
    assert EMCY.unpack(bytes(emcy[0].data))[0] == EmcyCode.PARAMETER
    rig.cluster.go_slack(WHEEL_ID)
    rig.run(0.2)
    assert not rig.wheel.command.enabled


def test_nmt_stop_and_start(rig):
    rig.cluster.set_pos(SERVO_ID, 15.0)
    rig.run(0.5)
    rig.send(NMT_ID, NMT.pack(NmtCommand.STOP, SERVO_ID))
    beats = [m for m in rig.collect(1.1) if m.arbitration_id == HEARTBEAT_BASE + SERVO_ID]
    assert HEARTBEAT.unpack(bytes(beats[-1].data))[0] == NmtState.STOPPED
    assert not rig.servo.command.enabled
    rig.send(NMT_ID, NMT.pack(NmtCommand.START, 0))  # broadcast
    rig.cluster.set_pos(SERVO_ID, 15.0)
    rig.run(1.0)
    assert rig.servo.command.enabled
    rig.send(NMT_ID, NMT.pack(NmtCommand.RESET_NODE, SERVO_ID))
    rig.run(0.1)
    assert len(rig.servo_node.mcu.resets) == 1 and rig.servo_node.mcu.boots == 2


def test_random_frames_never_escape_the_receive_path(rig):
    rng = np.random.default_rng(3)
    ids = [COMMAND_BASE + SERVO_ID, SDO_REQUEST_BASE + SERVO_ID, NMT_ID]
    for _ in range(300):
        arbitration_id = int(rng.choice(ids))
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 9)), dtype=np.uint8))
        if arbitration_id == NMT_ID and data[:1] in (b"\x81", b"\x82", b"\x02", b"\x80"):
            continue  # reset/stop are legitimate commands, not garbage
        rig.send(arbitration_id, data)
        rig.run(0.002)
    rig.run(0.1)
    assert rig.app is not None and rig.app.internal_errors == 0
    assert rig.app.rejected_frames > 100
    assert rig.servo_node.mcu.resets == []
    assert rig.cluster.get_type(SERVO_ID) == "V1.4"


def test_the_canopen_library_reads_a_module():
    """Unmodified python `canopen` as the SDO client (lockstep: its Notifier drives the clock)."""
    threads_before = set(threading.enumerate())
    r = Rig()
    network = canopen.Network()
    network.connect(interface="canbench", channel="ckbot", bitrate=250_000, world=r.world)
    try:
        node = network.add_node(SERVO_ID, canopen.objectdictionary.ObjectDictionary())
        assert node.sdo.upload(0x1000, 0) == b"V1.4"
        node.sdo.download(0x1054, 0, struct.pack("<H", 700))
        assert node.sdo.upload(0x1054, 0) == struct.pack("<H", 700)
        with pytest.raises(canopen.SdoAbortedError) as excinfo:
            node.sdo.upload(0x2000, 0)
        assert excinfo.value.code == sdo_abort.OBJECT_DOES_NOT_EXIST
    finally:
        network.disconnect()
        r.close()
    assert set(threading.enumerate()) <= threads_before


def test_the_canopen_library_uses_segmented_and_block_transfers_on_a_module():
    """The common stack's SDO server on a CKBot module: 0x1008 by segmented and by block upload,
    a 100-byte domain by segmented and by block download, as on a drive."""
    r = Rig()
    network = canopen.Network()
    network.connect(interface="canbench", channel="ckbot", bitrate=250_000, world=r.world)
    try:
        node = network.add_node(SERVO_ID, canopen.objectdictionary.ObjectDictionary())
        name = b"CKBot module (ModLab, simulated)"
        assert node.sdo.upload(0x1008, 0) == name
        with node.sdo.open(0x1008, 0, "rb", block_transfer=True) as stream:
            assert stream.read() == name
        data = bytes(range(100))
        node.sdo.download(0x2102, 0, data)
        assert node.sdo.upload(0x2102, 0) == data
        with node.sdo.open(0x2102, 0, "wb", size=100, block_transfer=True) as stream:
            stream.write(data[::-1])
        with node.sdo.open(0x2102, 0, "rb", block_transfer=True) as stream:
            assert stream.read() == data[::-1]
    finally:
        network.disconnect()
        r.close()
