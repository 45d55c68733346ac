"""CiA 301 services of a device on the simulated wire: NMT, heartbeat, SDO (every abort path), PDO.

The device under test is the DD drive's CANopen layer (its EDS) on an MCU with a minimal
application; a python-can bus on the same wire plays the master with raw frames.
"""

from __future__ import annotations

import struct

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.canopen import cob_id, sdo_abort
from canbench.firmware.canopen.device import CanopenDevice
from canbench.firmware.canopen.nmt_slave import NmtState
from canbench.firmware.drive.app import eds_path
from canbench.firmware.runtime.mcu import Mcu
from canbench.plant.world import World

NODE = 5
MASTER = 0x10


class DeviceApp:
    """A node that is only its CANopen services, polled every millisecond."""

    def __init__(self, mcu: Mcu, locked: list[bool]) -> None:
        self.lost: list[tuple[float, int]] = []
        self.syncs = 0
        self.device = CanopenDevice(
            mcu,
            NODE,
            eds_path(),
            config_locked=lambda: locked[0],
            on_sync=self._on_sync,
            on_heartbeat_lost=lambda node: self.lost.append((mcu.kernel.now_s, node)),
        )
        mcu.every(0.001, self.device.poll, name="comm")

    def _on_sync(self) -> None:
        self.syncs += 1
        od = self.device.od
        od.set(0x6041, 0, 0x0237)
        od.set(0x6077, 0, -12)
        od.set(0x6064, 0, -123456)
        od.set(0x606C, 0, 98765)
        od.set(0x6078, 0, 34)

    def shutdown(self) -> None:
        pass


class Bench:
    def __init__(self) -> None:
        self.world = World(7)
        self.kernel = self.world.kernel
        self.locked = [False]
        self.frames: list[tuple[float, can.Message]] = []
        self.master = CanbenchBus("can0", world=self.world, bitrate=1_000_000, node_name="master")
        self.world.wire("can0").add_tap(self._tap)
        self.mcu = Mcu(self.world, "dut", lambda mcu: DeviceApp(mcu, self.locked))
        self.kernel.run_for(0.002)

    def _tap(self, event) -> None:
        if event.msg is not None and event.sender != "master":
            self.frames.append((event.end_ns / 1e9, event.msg))

    @property
    def app(self) -> DeviceApp:
        return self.mcu.app

    def send(self, arbitration_id: int, data: bytes = b"", **kw) -> None:
        self.master.send(
            can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **kw)
        )

    def from_node(self, base: int, since_s: float = 0.0) -> list[can.Message]:
        return [m for t, m in self.frames if m.arbitration_id == base + NODE and t >= since_s]

    def sdo(self, request: bytes) -> bytes | None:
        start = self.kernel.now_s
        self.send(cob_id.SDO_RX_BASE + NODE, request)
        self.kernel.run_for(0.005)
        answers = self.from_node(cob_id.SDO_TX_BASE, start)
        assert len(answers) <= 1
        return bytes(answers[0].data) if answers else None

    def upload(self, index: int, sub: int) -> bytes:
        return self.sdo(struct.pack("<BHB4x", 0x40, index, sub))

    def download(self, index: int, sub: int, value: bytes, size_indicated: bool = True) -> bytes:
        command = 0x22 | (0x01 | (4 - len(value)) << 2 if size_indicated else 0)
        return self.sdo(struct.pack("<BHB", command, index, sub) + value.ljust(4, b"\0"))

    def nmt(self, command: int, node: int = NODE) -> None:
        self.send(cob_id.NMT, bytes([command, node]))
        self.kernel.run_for(0.003)

    def close(self) -> None:
        self.mcu.hold_in_reset()  # powers the node's CAN controller off
        self.master.shutdown()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def abort_code(answer: bytes) -> int | None:
    return struct.unpack_from("<I", answer, 4)[0] if answer[0] == 0x80 else None


# -- NMT and heartbeat -----------------------------------------------------------------------------
def test_boot_up_then_heartbeat_every_producer_period_in_pre_operational(bench):
    bench.kernel.run_for(0.5)
    beats = [(t, m) for t, m in bench.frames if m.arbitration_id == cob_id.HEARTBEAT_BASE + NODE]
    assert bytes(beats[0][1].data) == b"\x00"  # boot-up
    states = {bytes(m.data) for _, m in beats[1:]}
    assert states == {bytes([NmtState.PRE_OPERATIONAL])}
    gaps = [b[0] - a[0] for a, b in zip(beats[1:], beats[2:], strict=False)]
    assert len(beats) - 1 == pytest.approx(10, abs=1)
    assert all(gap == pytest.approx(0.050, abs=0.0015) for gap in gaps)


@pytest.mark.parametrize(
    ("command", "state"),
    [(0x01, NmtState.OPERATIONAL), (0x02, NmtState.STOPPED), (0x80, NmtState.PRE_OPERATIONAL)],
)
def test_nmt_commands_change_the_state_the_heartbeat_reports(bench, command, state):
    bench.nmt(0x01)
    bench.nmt(command, node=0)  # broadcast
    since = bench.kernel.now_s
    bench.kernel.run_for(0.12)
    assert bench.app.device.nmt.state is state
    assert {bytes(m.data) for m in bench.from_node(cob_id.HEARTBEAT_BASE, since)} == {
        bytes([state])
    }


def test_nmt_for_another_node_is_ignored_and_a_malformed_one_is_counted(bench):
    bench.nmt(0x01, node=NODE + 1)
    assert bench.app.device.nmt.state is NmtState.PRE_OPERATIONAL
    bench.send(cob_id.NMT, b"\x01")  # one byte: not an NMT frame
    bench.send(cob_id.NMT, bytes([0x33, NODE]))  # unknown command specifier
    bench.kernel.run_for(0.003)
    assert bench.app.device.rejected_frames == 2
    assert bench.app.device.nmt.state is NmtState.PRE_OPERATIONAL


def test_reset_communication_restores_defaults_and_reset_node_reboots(bench):
    assert bench.download(0x1017, 0, struct.pack("<H", 100))[0] == 0x60
    since = bench.kernel.now_s
    bench.nmt(0x82)
    assert bench.from_node(cob_id.HEARTBEAT_BASE, since)[0].data == bytearray(b"\x00")
    assert bench.upload(0x1017, 0)[4:6] == struct.pack("<H", 50)
    boots = bench.mcu.boots
    bench.nmt(0x81)
    bench.kernel.run_for(0.01)
    assert bench.mcu.boots == boots + 1
    assert bench.app.device.nmt.state is NmtState.PRE_OPERATIONAL


def test_producer_time_zero_silences_the_heartbeat(bench):
    bench.download(0x1017, 0, struct.pack("<H", 0))
    since = bench.kernel.now_s
    bench.kernel.run_for(0.3)
    assert bench.from_node(cob_id.HEARTBEAT_BASE, since) == []


def test_consumer_raises_one_event_after_the_consumer_time_and_only_once_heard(bench):
    bench.kernel.run_for(0.5)
    assert bench.app.lost == []  # never heard: not monitored
    beat = can.Message(
        arbitration_id=cob_id.HEARTBEAT_BASE + MASTER, data=[0x05], is_extended_id=False
    )
    task = bench.master.send_periodic(beat, 0.05)
    bench.kernel.run_for(0.5)
    task.stop()
    stopped_s = bench.kernel.now_s
    bench.kernel.run_for(0.5)
    assert len(bench.app.lost) == 1
    lost_s, node = bench.app.lost[0]
    assert node == MASTER
    # last beat at most one period before the stop; the event after 150 ms (+ one poll)
    assert stopped_s - 0.05 + 0.150 <= lost_s <= stopped_s + 0.150 + 0.002


# -- SDO -------------------------------------------------------------------------------------------
def test_expedited_upload_of_device_type_and_identity(bench):
    answer = bench.upload(0x1000, 0)
    assert answer[:4] == bytes([0x43, 0x00, 0x10, 0x00])
    assert struct.unpack_from("<I", answer, 4)[0] == 0x00020192
    assert bench.upload(0x1018, 0)[0] == 0x4F  # 1 byte: n = 3
    assert struct.unpack_from("<I", bench.upload(0x1018, 1), 4)[0] == 0x0000CB01
    assert struct.unpack_from("<I", bench.upload(0x1014, 0), 4)[0] == 0x80 + NODE


def test_download_then_upload_round_trip_with_and_without_size(bench):
    assert bench.download(0x6071, 0, struct.pack("<h", -250)) == bytes(
        [0x60, 0x71, 0x60, 0x00, 0, 0, 0, 0]
    )
    assert struct.unpack_from("<h", bench.upload(0x6071, 0), 4)[0] == -250
    assert bench.download(0x1017, 0, struct.pack("<H", 75), size_indicated=False)[0] == 0x60
    assert struct.unpack_from("<H", bench.upload(0x1017, 0), 4)[0] == 75


ABORT_CASES = {
    "object does not exist": (
        struct.pack("<BHB4x", 0x40, 0x1234, 0),
        sdo_abort.OBJECT_DOES_NOT_EXIST,
    ),
    "sub-index does not exist": (
        struct.pack("<BHB4x", 0x40, 0x1018, 9),
        sdo_abort.SUB_INDEX_DOES_NOT_EXIST,
    ),
    "write to read-only": (
        struct.pack("<BHBI", 0x23, 0x1000, 0, 1),
        sdo_abort.WRITE_TO_READ_ONLY,
    ),
    "read of write-only": (
        struct.pack("<BHB4x", 0x40, 0x2000, 3),
        sdo_abort.READ_OF_WRITE_ONLY,
    ),
    "length mismatch": (
        struct.pack("<BHBI", 0x23, 0x1017, 0, 50),  # 4 bytes to a u16
        sdo_abort.DATA_TYPE_LENGTH_MISMATCH,
    ),
    "value range": (
        struct.pack("<BHBh2x", 0x2B, 0x6071, 0, 1001),  # target torque limit is +-1000
        sdo_abort.VALUE_TOO_HIGH,
    ),
    "command specifier": (
        struct.pack("<BHB4x", 0xE0, 0x1000, 0),
        sdo_abort.COMMAND_SPECIFIER_NOT_VALID,
    ),
    "segment without transfer": (
        struct.pack("<BHB4x", 0x60, 0x1000, 0),
        sdo_abort.COMMAND_SPECIFIER_NOT_VALID,
    ),
    "segmented download of the wrong size": (
        struct.pack("<BHBI", 0x21, 0x1017, 0, 4),  # 4 bytes announced for a u16
        sdo_abort.DATA_TYPE_LENGTH_MISMATCH,
    ),
}


@pytest.mark.parametrize("case", sorted(ABORT_CASES))
def test_every_bad_request_is_answered_with_its_abort_code(bench, case):
    request, code = ABORT_CASES[case]
    answer = bench.sdo(request)
    assert answer is not None
    assert answer[0] == 0x80
    assert answer[1:4] == request[1:4]  # the multiplexer of the request
    assert abort_code(answer) == code


def test_short_sdo_frame_is_answered_with_an_abort(bench):
    answer = bench.sdo(bytes([0x40, 0x00, 0x10]))
    assert abort_code(answer) == sdo_abort.COMMAND_SPECIFIER_NOT_VALID


def test_pdo_parameters_are_refused_while_the_device_state_locks_them(bench):
    bench.locked[0] = True
    answer = bench.download(0x1800, 2, bytes([2]))
    assert abort_code(answer) == sdo_abort.CANNOT_TRANSFER_DEVICE_STATE
    answer = bench.download(0x1016, 1, struct.pack("<I", 0))
    assert abort_code(answer) == sdo_abort.CANNOT_TRANSFER_DEVICE_STATE
    bench.locked[0] = False
    assert bench.download(0x1800, 2, bytes([2]))[0] == 0x60


def test_a_valid_pdo_keeps_its_cob_id_until_invalidated(bench):
    new = 0x190
    answer = bench.download(0x1800, 1, struct.pack("<I", new))
    assert abort_code(answer) == sdo_abort.VALUE_RANGE_EXCEEDED
    assert bench.download(0x1800, 1, struct.pack("<I", 0x80000000 | 0x185))[0] == 0x60
    assert bench.download(0x1800, 1, struct.pack("<I", new))[0] == 0x60
    bench.nmt(0x01)
    since = bench.kernel.now_s
    bench.send(cob_id.SYNC)
    bench.kernel.run_for(0.003)
    ids = {m.arbitration_id for t, m in bench.frames if t >= since}
    assert new in ids
    assert cob_id.TPDO1_BASE + NODE not in ids


def test_stopped_node_answers_no_sdo_and_counts_it(bench):
    bench.nmt(0x02)
    assert bench.upload(0x1000, 0) is None
    assert bench.app.device.rejected_frames == 1


# -- PDO -------------------------------------------------------------------------------------------
def test_tpdos_go_out_on_every_sync_with_the_eds_layout(bench):
    bench.nmt(0x01)
    since = bench.kernel.now_s
    for _ in range(4):
        bench.send(cob_id.SYNC)
        bench.kernel.run_for(0.005)
    tpdo1 = bench.from_node(cob_id.TPDO1_BASE, since)
    tpdo2 = bench.from_node(cob_id.TPDO2_BASE, since)
    assert len(tpdo1) == len(tpdo2) == 4
    assert struct.unpack("<Hhi", tpdo1[0].data) == (0x0237, -12, -123456)
    assert struct.unpack("<ih", tpdo2[0].data) == (98765, 34)


def test_no_pdos_in_pre_operational(bench):
    bench.send(cob_id.RPDO1_BASE + NODE, struct.pack("<Hh", 6, 100))
    bench.kernel.run_for(0.002)
    bench.send(cob_id.SYNC)
    bench.kernel.run_for(0.005)
    assert bench.from_node(cob_id.TPDO1_BASE) == []
    assert bench.app.device.rejected_frames == 1
    assert bench.app.device.od.get(0x6071) == 0


def test_rpdo_is_applied_at_the_next_sync_not_before(bench):
    bench.nmt(0x01)
    bench.send(cob_id.RPDO1_BASE + NODE, struct.pack("<Hh", 0x0F, -300))
    bench.kernel.run_for(0.005)
    od = bench.app.device.od
    assert (od.get(0x6040), od.get(0x6071)) == (0, 0)
    bench.send(cob_id.SYNC)
    bench.kernel.run_for(0.003)
    assert (od.get(0x6040), od.get(0x6071)) == (0x0F, -300)


def test_short_rpdo_is_not_processed_and_raises_emcy_8210(bench):
    bench.nmt(0x01)
    bench.send(cob_id.RPDO1_BASE + NODE, b"\x0f\x00")
    bench.kernel.run_for(0.002)
    bench.send(cob_id.SYNC)
    bench.kernel.run_for(0.005)
    assert bench.app.device.od.get(0x6040) == 0
    emcy = bench.from_node(cob_id.EMCY_BASE)
    assert len(emcy) == 1
    code, register = struct.unpack_from("<HB", emcy[0].data)
    assert (code, register & 0x11) == (0x8210, 0x11)  # generic + communication
    assert bench.app.device.rejected_frames == 1


def test_remote_frames_and_out_of_range_rpdo_values_never_escape(bench):
    bench.nmt(0x01)
    bench.send(cob_id.SDO_RX_BASE + NODE, b"", is_remote_frame=True)
    bench.send(cob_id.RPDO1_BASE + NODE, struct.pack("<Hh", 0x06, 2000))  # torque beyond 1000
    bench.kernel.run_for(0.002)  # SYNC (0x080) would win arbitration over the queued RPDO
    bench.send(cob_id.SYNC)
    bench.kernel.run_for(0.005)
    device = bench.app.device
    assert device.rejected_frames == 1
    assert device.od.get(0x6040) == 0x06 and device.od.get(0x6071) == 0
    assert device.rpdos[0].refused_values == 1
