"""SDO transfers of the one CANopen stack (CiA 301 section 7.2.4): segmented and block transfers
with the python `canopen` library as the client, each abort code CiA 301 lists for a case this
server can meet, and `canopen`'s own `LocalNode` as the reference where CiA 301 leaves no choice.

Raw frames come from a master bus on the device's wire (the `Bench` of test_canopen_device: the
drive's CANopen layer, polled every millisecond); the library runs in lockstep (its Notifier's
`recv` runs virtual time, paced beside the client's thread: see `busdrivers.interface`).
"""

from __future__ import annotations

import struct
import threading

import can
import canopen
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.canopen import cob_id, sdo_abort
from canbench.firmware.canopen.sdo_crc import crc16_ccitt
from canbench.firmware.canopen.sdo_server import SDO_SERVER_TIMEOUT_S
from canbench.firmware.drive.app import eds_path
from canbench.plant.world import World
from hil_tests.test_canopen_device import NODE, Bench, abort_code
from hil_tests.test_drive_canopen_master import NODE_ID as DRIVE_ID
from hil_tests.test_drive_canopen_master import RollerRig

DEVICE_NAME = b"canbench DD torque-motor drive"
HOST_DATA = 0x2001
DOMAIN = bytes(range(100))


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


@pytest.fixture
def drive_client():
    """The `canopen` library's SDO client on a whole DD drive node (its firmware, its EDS)."""
    threads_before = set(threading.enumerate())
    world = World(5)
    rig = RollerRig(world)
    network = canopen.Network()
    network.connect(interface="canbench", channel="can0", bitrate=1_000_000, world=world)
    node = network.add_node(DRIVE_ID, eds_path())
    try:
        yield node
    finally:
        network.disconnect()
        rig.mcu.hold_in_reset()
    assert set(threading.enumerate()) <= threads_before


# -- the canopen library as the client ------------------------------------------------------------
def test_canopen_reads_the_device_name_by_segmented_and_by_block_upload(drive_client):
    assert drive_client.sdo.upload(0x1008, 0) == DEVICE_NAME  # 30 bytes: segmented
    with drive_client.sdo.open(0x1008, 0, "rb", block_transfer=True) as stream:
        assert stream.read() == DEVICE_NAME
    assert drive_client.sdo[0x1009].raw.startswith("DD-1")
    assert drive_client.sdo[0x100A].raw.startswith("canbench drive firmware")


def test_canopen_writes_a_100_byte_domain_by_segmented_and_by_block_download(drive_client):
    drive_client.sdo.download(HOST_DATA, 0, DOMAIN)
    assert drive_client.sdo.upload(HOST_DATA, 0) == DOMAIN
    backwards = DOMAIN[::-1]
    with drive_client.sdo.open(HOST_DATA, 0, "wb", size=100, block_transfer=True) as stream:
        stream.write(backwards)
    with drive_client.sdo.open(HOST_DATA, 0, "rb", block_transfer=True) as stream:
        assert stream.read() == backwards


def test_expedited_sdo_round_trips_beside_the_notifier_take_virtual_milliseconds(drive_client):
    """The Notifier's lockstep `recv` is paced beside the client's thread: the drive answers each
    request within its 1 ms poll, and the client's next request follows within milliseconds,
    not after the seconds a free-running Notifier would let pass."""
    world = drive_client.network.bus.world
    with CanbenchBus("can0", world=world, node_name="observer") as observer:
        for _ in range(20):
            assert drive_client.sdo[0x1000].raw == 0x00020192
        frames = list(iter(lambda: observer.recv(0), None))
    requests = [m.timestamp for m in frames if m.arbitration_id == 0x600 + DRIVE_ID]
    answers = [m.timestamp for m in frames if m.arbitration_id == 0x580 + DRIVE_ID]
    assert len(requests) == len(answers) == 20
    assert max(a - r for r, a in zip(requests, answers, strict=True)) <= 0.005
    gaps = sorted(r - a for a, r in zip(answers[:-1], requests[1:], strict=True))
    assert gaps[len(gaps) // 2] <= 0.02


@pytest.mark.parametrize(
    ("access", "code"),
    [
        (lambda n: n.sdo.upload(0x2FFF, 0), sdo_abort.OBJECT_DOES_NOT_EXIST),
        (lambda n: n.sdo.upload(0x1018, 9), sdo_abort.SUB_INDEX_DOES_NOT_EXIST),
        (lambda n: n.sdo.upload(0x2000, 3), sdo_abort.READ_OF_WRITE_ONLY),
        (lambda n: n.sdo.download(0x1008, 0, b"another name"), sdo_abort.WRITE_TO_READ_ONLY),
        (lambda n: n.sdo.download(0x1017, 0, b"\x01\x00\x00"), sdo_abort.DATA_TYPE_LENGTH_MISMATCH),
        (lambda n: n.sdo.download(HOST_DATA, 0, bytes(300)), sdo_abort.DATA_TYPE_LENGTH_TOO_HIGH),
        (
            lambda n: n.sdo.download(0x6071, 0, struct.pack("<h", 1001)),
            sdo_abort.VALUE_TOO_HIGH,
        ),
        (lambda n: n.sdo.download(0x1029, 1, b"\x03"), sdo_abort.VALUE_TOO_HIGH),
        (lambda n: n.sdo.download(0x2000, 3, b"\x00"), sdo_abort.VALUE_TOO_LOW),
    ],
)
def test_canopen_sees_the_abort_code_of_each_refused_access(drive_client, access, code):
    with pytest.raises(canopen.SdoAbortedError) as excinfo:
        access(drive_client)
    assert excinfo.value.code == code


# -- protocol aborts, raw frames ------------------------------------------------------------------
def _segment_upload(bench: Bench, toggle: int) -> bytes | None:
    return bench.sdo(bytes([0x60 | toggle]) + bytes(7))


def test_segmented_upload_alternates_the_toggle_and_aborts_a_repeated_one(bench):
    """CiA 301 7.2.4.3.4: the toggle starts at 0 and alternates; otherwise abort 0x05030000."""
    initiate = bench.upload(0x1008, 0)
    assert initiate[0] == 0x41 and struct.unpack_from("<I", initiate, 4)[0] == len(DEVICE_NAME)
    first = _segment_upload(bench, 0x00)
    assert first == bytes([0x00]) + DEVICE_NAME[:7]
    repeated = _segment_upload(bench, 0x00)
    assert abort_code(repeated) == sdo_abort.TOGGLE_BIT_NOT_ALTERNATED
    assert repeated[1:4] == struct.pack("<HB", 0x1008, 0)  # the transfer's object


def test_segmented_download_checks_toggle_and_announced_size(bench):
    assert bench.sdo(struct.pack("<BHBI", 0x21, HOST_DATA, 0, 10))[0] == 0x60
    assert bench.sdo(bytes([0x00]) + b"abcdefg")[0] == 0x20  # toggle 0
    # the last segment (c = 1, n = 4: 3 bytes), toggle 1: 10 bytes as announced
    assert bench.sdo(bytes([0x10 | 4 << 1 | 1]) + b"hij" + bytes(4))[0] == 0x30
    assert bench.upload(HOST_DATA, 0)[0] == 0x41
    assert bench.sdo(struct.pack("<BHBI", 0x21, HOST_DATA, 0, 10))[0] == 0x60
    short = bench.sdo(bytes([0x00 | 1]) + b"abcdefg")  # 7 bytes, ends: not the 10 announced
    assert abort_code(short) == sdo_abort.DATA_TYPE_LENGTH_MISMATCH


def test_a_transfer_whose_client_falls_silent_is_aborted_after_the_sdo_timeout(bench):
    """The server's SDO timeout runs on the MCU's virtual clock: abort 0x05040000, once."""
    request_s = bench.kernel.now_s
    bench.upload(0x1008, 0)
    bench.kernel.run_for(SDO_SERVER_TIMEOUT_S + 0.01)
    _initiate, *answers = bench.from_node(cob_id.SDO_TX_BASE, request_s)
    assert len(answers) == 1
    assert abort_code(bytes(answers[0].data)) == sdo_abort.SDO_PROTOCOL_TIMED_OUT
    assert answers[0].timestamp >= request_s + SDO_SERVER_TIMEOUT_S
    assert abort_code(_segment_upload(bench, 0x00)) == sdo_abort.COMMAND_SPECIFIER_NOT_VALID


def test_block_upload_with_a_block_size_outside_1_to_127_is_aborted(bench):
    for blksize in (0, 128):
        answer = bench.sdo(struct.pack("<BHBBB2x", 0xA4, 0x1008, 0, blksize, 0))
        assert abort_code(answer) == sdo_abort.INVALID_BLOCK_SIZE


def _block_download(bench: Bench, data: bytes, crc: int | None = None) -> list[bytes | None]:
    """A raw block download in one block; the answers to the initiate, the block and the end."""
    answers = [bench.sdo(struct.pack("<BHBI", 0xC6, HOST_DATA, 0, len(data)))]
    segments = [data[i : i + 7] for i in range(0, len(data), 7)]
    for seqno, chunk in enumerate(segments[:-1], start=1):
        bench.send(cob_id.SDO_RX_BASE + NODE, bytes([seqno]) + chunk)
    answers.append(bench.sdo(bytes([0x80 | len(segments)]) + segments[-1].ljust(7, b"\0")))
    unused = 7 - len(segments[-1])
    crc = crc16_ccitt(data) if crc is None else crc
    answers.append(bench.sdo(struct.pack("<BH5x", 0xC1 | unused << 2, crc)))
    return answers


def test_block_download_acknowledges_the_block_and_checks_the_crc(bench):
    initiate, ack, end = _block_download(bench, DOMAIN[:20])
    assert initiate[0] == 0xA4 and initiate[4] == 127  # CRC supported, block size 127
    assert ack[:3] == bytes([0xA2, 3, 127])  # three segments received in sequence
    assert end[0] == 0xA1
    *_, bad = _block_download(bench, DOMAIN[:20], crc=crc16_ccitt(DOMAIN[:20]) ^ 1)
    assert abort_code(bad) == sdo_abort.CRC_ERROR


def test_block_download_sequence_number_zero_is_aborted(bench):
    bench.sdo(struct.pack("<BHBI", 0xC6, HOST_DATA, 0, 20))
    assert abort_code(bench.sdo(bytes([0x00]) + bytes(7))) == sdo_abort.INVALID_SEQUENCE_NUMBER


def test_a_lost_block_segment_is_acknowledged_short_and_sent_again(bench):
    """CiA 301: the server acknowledges the last segment received in sequence."""
    data = DOMAIN[:21]
    bench.sdo(struct.pack("<BHBI", 0xC6, HOST_DATA, 0, len(data)))
    bench.send(cob_id.SDO_RX_BASE + NODE, bytes([1]) + data[:7])
    # segment 2 lost; segment 3, the last, arrives out of sequence
    ack = bench.sdo(bytes([0x83]) + data[14:21])
    assert ack[:2] == bytes([0xA2, 1])
    bench.send(cob_id.SDO_RX_BASE + NODE, bytes([1]) + data[7:14])
    assert bench.sdo(bytes([0x82]) + data[14:21])[:2] == bytes([0xA2, 2])
    assert bench.sdo(struct.pack("<BH5x", 0xC1, crc16_ccitt(data)))[0] == 0xA1
    assert bench.app.device.od.get_bytes(HOST_DATA) == data


def test_block_upload_below_the_protocol_switch_threshold_is_an_ordinary_upload(bench):
    answer = bench.sdo(struct.pack("<BHBBB2x", 0xA4, 0x1008, 0, 127, 64))
    assert answer[0] == 0x41  # switched: initiate upload response, segmented, size indicated


def test_a_client_abort_ends_the_transfer_without_an_answer(bench):
    bench.upload(0x1008, 0)
    assert bench.sdo(struct.pack("<BHBI", 0x80, 0x1008, 0, sdo_abort.GENERAL_ERROR)) is None
    assert abort_code(_segment_upload(bench, 0x00)) == sdo_abort.COMMAND_SPECIFIER_NOT_VALID


# -- canopen's LocalNode as the reference ---------------------------------------------------------
class LocalReference:
    """`canopen.LocalNode` with the drive's EDS on a python-can virtual bus, asked raw frames."""

    def __init__(self) -> None:
        self.network = canopen.Network()
        self.network.connect(
            interface="virtual", channel="sdo-reference", receive_own_messages=False
        )
        self.node = canopen.LocalNode(NODE, eds_path())
        self.network.add_node(self.node)
        self.client = can.Bus(interface="virtual", channel="sdo-reference")

    def sdo(self, request: bytes) -> bytes | None:
        self.client.send(
            can.Message(arbitration_id=0x600 + NODE, data=request, is_extended_id=False)
        )
        while (answer := self.client.recv(1.0)) is not None:
            if answer.arbitration_id == 0x580 + NODE:
                return bytes(answer.data)
        return None

    def close(self) -> None:
        self.client.shutdown()
        self.network.disconnect()


SAME_ANSWER_SEQUENCES = {
    "expedited upload": [struct.pack("<BHB4x", 0x40, 0x1017, 0)],
    "expedited download, size indicated": [
        struct.pack("<BHBH2x", 0x2B, 0x1017, 0, 100),
        struct.pack("<BHB4x", 0x40, 0x1017, 0),
    ],
    "segmented upload": [struct.pack("<BHB4x", 0x40, 0x1008, 0)]
    + [bytes([0x60 | (k % 2) << 4]) + bytes(7) for k in range(5)],
    "segmented upload, toggle not alternated": [
        struct.pack("<BHB4x", 0x40, 0x1009, 0),
        bytes([0x60]) + bytes(7),
        bytes([0x60]) + bytes(7),
    ],
    "segmented download": [
        struct.pack("<BHBI", 0x21, HOST_DATA, 0, 9),
        bytes([0x00]) + b"segment",
        bytes([0x10 | 5 << 1 | 1]) + b"s!" + bytes(5),
        struct.pack("<BHB4x", 0x40, HOST_DATA, 0),
        bytes([0x60]) + bytes(7),
        bytes([0x70]) + bytes(7),
    ],
}


@pytest.mark.parametrize("case", sorted(SAME_ANSWER_SEQUENCES))
def test_local_node_and_our_server_answer_alike(bench, case):
    reference = LocalReference()
    try:
        for request in SAME_ANSWER_SEQUENCES[case]:
            assert bench.sdo(request) == reference.sdo(request), request.hex()
    finally:
        reference.close()
