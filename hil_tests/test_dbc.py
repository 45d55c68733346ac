"""The project's one DBC: it parses strictly, ids and signals do not clash, the cantools command
line decodes and plots a canbench log with it, every frame every bench sends decodes with it, the
generator still writes it, and the drive PDOs agree with the drive's EDS."""

import os
import re
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from canbench.firmware.canopen.emcy import EMCY_FRAME
from canbench.firmware.ckbot import protocol as ckbot
from canbench.tools import dbc_generate
from canbench.tools.decode import (
    MIN_LENGTH_ATTRIBUTE,
    bench_dbc_path,
    decode_frame,
    decode_log,
    load_dbc,
    shipped_dbc_path,
)
from canbench.tools.runner import RunOptions, run_scenario

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "firmware" / "canbench.dbc"
EDS = REPO / "firmware" / "drive" / "dd_drive.eds"
DRIVES = ("DRIVE_SQUEEZE", "DRIVE_LEFT", "DRIVE_RIGHT")
# CiA 301 PDOs: (DBC suffix, COB-ID base, communication record, mapping record)
PDOS = (
    ("RPDO1", 0x200, 0x1400, 0x1600),
    ("TPDO1", 0x180, 0x1800, 0x1A00),
    ("TPDO2", 0x280, 0x1801, 0x1A01),
)
#: every bench, briefly (scenario, seconds, faults); the pot faults make the nodes send EMCY
BENCH_RUNS = {
    "demo": ("demo", 0.2, ()),
    "gripper": ("gripper", 1.0, ()),
    "gripper-pot-open": ("gripper", 1.0, ("sensor:pot:open@0.5",)),
    "edge-roll": ("edge-roll", 3.0, ()),
    "whole-arm": ("whole-arm", 2.0, ()),
    "whole-arm-pot-open": ("whole-arm", 2.0, ("sensor:pot1:open@1.0",)),
}
CKBOT_NODES = range(1, 33)  # the scaling benchmark's largest chain
needs_fragments = pytest.mark.skipif(
    not dbc_generate.FRAGMENT_DIR.is_dir(), reason="the DBC fragments are in a source checkout only"
)
SIGNED_TYPES = {0x2, 0x3, 0x4, 0x15}  # CiA 301 INTEGER8/16/32/64
UNSIGNED_TYPES = {0x1, 0x5, 0x6, 0x7, 0x1B}  # BOOLEAN, UNSIGNED8/16/32/64


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC, database_format="dbc", strict=True)


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("dbc") / "demo.log"
    run_scenario(RunOptions("demo", duration_s=0.2, log_path=path))
    return path


@pytest.fixture(scope="module", params=sorted(BENCH_RUNS))
def bench_log(request, tmp_path_factory):
    scenario, duration_s, faults = BENCH_RUNS[request.param]
    path = tmp_path_factory.mktemp("bench") / f"{request.param}.log"
    run_scenario(RunOptions(scenario, duration_s=duration_s, log_path=path, faults=faults))
    return path


def test_the_shipped_dbc_is_the_repository_file():
    # installed (a copy in site-packages) or editable (the file itself): the same bytes
    assert shipped_dbc_path().read_bytes() == DBC.read_bytes()
    assert load_dbc().messages


def test_identifiers_and_names_are_unique(db):
    keys = [(m.frame_id, m.is_extended_frame) for m in db.messages]
    assert len(keys) == len(set(keys)), "two messages share an identifier"
    names = [m.name for m in db.messages]
    assert len(names) == len(set(names))


def _bits(signal, length_bytes):
    """Set of payload bit positions a signal occupies (little or big endian)."""
    if signal.byte_order == "little_endian":
        return {signal.start + i for i in range(signal.length)}
    positions, bit = set(), signal.start
    for _ in range(signal.length):  # Motorola: count down within a byte, then the next byte
        positions.add(bit)
        bit = bit - 1 if bit % 8 else bit + 15
    assert max(positions) < 8 * length_bytes
    return positions


@pytest.mark.parametrize("message_name", [m.name for m in load_dbc(DBC).messages])
def test_signals_fit_their_message_and_do_not_overlap(db, message_name):
    message = db.get_message_by_name(message_name)
    used: dict[int, str] = {}
    for signal in message.signals:
        if signal.multiplexer_ids:  # multiplexed signals share bits by design
            continue
        bits = _bits(signal, message.length)
        assert max(bits) < 8 * message.length, f"{signal.name} runs past the payload"
        clash = {used[b] for b in bits if b in used}
        assert not clash, f"{signal.name} overlaps {clash}"
        used.update(dict.fromkeys(bits, signal.name))


def test_every_sender_and_receiver_is_a_declared_node(db):
    nodes = {node.name for node in db.nodes}
    for message in db.messages:
        assert set(message.senders) <= nodes, message.name
        for signal in message.signals:
            assert set(signal.receivers) <= nodes | {"Vector__XXX"}, (message.name, signal.name)


def test_the_demo_payload_layout_matches_the_demo_scenario(db):
    counter, sample = 513, -707  # demo.py: u16 counter, i16 sample, little endian
    payload = counter.to_bytes(2, "little") + sample.to_bytes(2, "little", signed=True)
    assert db.decode_message(0x020, payload) == {"counter": counter, "sample": sample}
    assert db.get_message_by_frame_id(0x021).length == 4


def test_cantools_decode_reads_a_canbench_candump_log(demo_log):
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DBC)],
        stdin=demo_log.open("rb"),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    counters = [int(v) for v in re.findall(r"DemoSensor\(\s*counter: (\d+)", result.stdout)]
    assert counters == list(range(len(counters))) and len(counters) == 20
    assert result.stdout.count("DemoEcho(") == 20


def test_cantools_plot_draws_a_canbench_log_headless(demo_log, tmp_path):
    out = tmp_path / "sample.png"
    env = dict(os.environ, MPLBACKEND="Agg")
    subprocess.run(
        [sys.executable, "-m", "cantools", "plot", str(DBC), "DemoSensor.sample", "-o", str(out)],
        stdin=demo_log.open("rb"),
        capture_output=True,
        env=env,
        timeout=120,
        check=True,
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- the drive's EDS against the DBC -------------------------------------------------------------
def _pdo_messages(db):
    names = {m.name for m in db.messages}
    return [(d, p) for d in DRIVES for p in PDOS if f"{d}_{p[0]}" in names]


def test_the_drive_eds_passes_the_canopen_parser():
    import canopen

    od = canopen.import_od(str(EDS), node_id=1)
    for index in (0x1000, 0x1018, 0x6040, 0x6041, 0x6071, 0x6077):
        assert index in od, f"EDS lacks 0x{index:04X}"


def test_the_dbc_pdo_layouts_match_the_eds_pdo_mapping(db):
    pdo_messages = _pdo_messages(db)
    assert len(pdo_messages) == len(DRIVES) * len(PDOS), "a drive PDO is missing from the DBC"
    import canopen
    from canopen.objectdictionary import ODVariable

    assert len(pdo_messages) == len(DRIVES) * len(PDOS), "some drive PDOs missing in the DBC"
    for drive, (suffix, cob_base, comm_index, map_index) in pdo_messages:
        message = db.get_message_by_name(f"{drive}_{suffix}")
        node_id = message.frame_id - cob_base
        od = canopen.import_od(str(EDS), node_id=node_id)
        assert od[comm_index][1].default & 0x7FF == message.frame_id, message.name
        mapping = od[map_index]
        entries = [mapping[sub].default for sub in range(1, mapping[0].default + 1)]
        signals = sorted(message.signals, key=lambda s: s.start)
        assert len(signals) == len(entries), message.name
        offset = 0
        for entry, signal in zip(entries, signals, strict=True):
            index, subindex, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            where = f"{message.name}.{signal.name} <- 0x{index:04X}sub{subindex}"
            assert signal.byte_order == "little_endian", where  # CANopen is little endian
            assert (signal.start, signal.length) == (offset, length), where
            entry_obj = od[index]
            obj = entry_obj if isinstance(entry_obj, ODVariable) else entry_obj[subindex]
            assert 8 * len(obj.encode_raw(0)) == length, where
            if obj.data_type in SIGNED_TYPES:
                assert signal.is_signed, where
            elif obj.data_type in UNSIGNED_TYPES:
                assert not signal.is_signed, where
            offset += length
        assert message.length == offset // 8, message.name


# -- every frame of every bench -----------------------------------------------------------------
def test_every_frame_of_a_bench_log_decodes_with_the_shipped_dbc(bench_log):
    frames = list(decode_log(bench_log))
    assert len(frames) > 20
    for frame in frames:
        assert not frame.is_error and not frame.is_remote, frame.format()
        assert frame.message_name is not None, f"unknown id: {frame.format()}"
        assert frame.signals is not None and frame.problem is None, frame.format()


def _cantools_decode(log, *options, dbc=DBC):
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", *options, str(dbc)],
        stdin=log.open("rb"),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return result.stdout.splitlines()


def test_cantools_decode_knows_every_frame_of_a_bench_log(bench_log, db):
    decoded = re.compile(r" :: \w+\(")
    strict = _cantools_decode(bench_log)
    assert strict and not [line for line in strict if "Unknown frame id" in line]
    for line in strict:  # strict cantools refuses short frames, even ones the DBC allows
        if decoded.search(line):
            continue
        frame = re.search(r" ([0-9A-F]{3})#([0-9A-F]*) .*Wrong data size: (\d+) instead", line)
        assert frame, line
        message = db.get_message_by_frame_id(int(frame[1], 16))
        assert int(frame[3]) >= message.dbc.attributes[MIN_LENGTH_ATTRIBUTE].value, line
    loose = _cantools_decode(bench_log, "--no-strict")  # allow_truncated: every frame decodes
    assert len(loose) == len(strict)
    assert [line for line in loose if not decoded.search(line)] == []


# -- one DBC per bench -----------------------------------------------------------------------------
def _bench_of(log):
    return BENCH_RUNS[log.stem][0]


def _bench_db(bench):
    return cantools.database.load_file(bench_dbc_path(bench), database_format="dbc", strict=True)


def test_every_frame_of_a_bench_log_decodes_strictly_with_its_bench_dbc(bench_log):
    """The bench's own DBC, loaded strictly, decodes every frame of its wire with
    allow_truncated=False: one layout per identifier, the length each node really sends."""
    db = _bench_db(_bench_of(bench_log))
    frames = [m for m in can.LogReader(bench_log) if not m.is_error_frame]
    assert len(frames) > 20
    for msg in frames:
        db.decode_message(msg.arbitration_id, bytes(msg.data), allow_truncated=False)


def test_cantools_decode_strict_decodes_every_frame_with_the_bench_dbc(bench_log):
    dbc = bench_dbc_path(_bench_of(bench_log))
    lines = _cantools_decode(bench_log, dbc=dbc)
    frames = [m for m in can.LogReader(bench_log) if not m.is_error_frame]
    decoded = [line for line in lines if re.search(r" :: \w+\(", line)]
    assert len(decoded) == len(frames) and len(lines) >= len(frames)


@pytest.mark.parametrize("bench", sorted(dbc_generate.BENCH_DBCS))
def test_each_bench_dbc_carries_its_wires_bitrate(bench, tmp_path):
    summary = run_scenario(RunOptions(bench, duration_s=0.01))
    db = _bench_db(bench)
    assert db.dbc.attributes["Baudrate"].value == summary["bus"]["bitrate_bps"]


def test_a_bench_dbc_has_one_heartbeat_layout_its_nodes_send():
    gripper, whole_arm = _bench_db("gripper"), _bench_db("whole-arm")
    assert gripper.get_message_by_name("Heartbeat_1").length == 1  # CiA 301: NMT state only
    assert gripper.get_message_by_name("Heartbeat_16").length == 1  # the supervisor's
    assert whole_arm.get_message_by_name("Heartbeat_1").length == 3  # CKBot: + type, errors
    assert not [m for m in gripper.messages if m.name.startswith("Ckbot")]


def test_canbench_decode_names_the_gripper_wire_services(tmp_path):
    path = tmp_path / "gripper.log"
    run_scenario(RunOptions("gripper", duration_s=0.3, log_path=path))
    text = "\n".join(frame.format() for frame in decode_log(path))
    for name in ("NMT(", "SYNC()", "Heartbeat_1(NmtState=", "Heartbeat_16(", "SdoRequest_2("):
        assert name in text
    for name in ("SdoResponse_3(", "DRIVE_LEFT_TPDO1(", "GripperStatus("):
        assert name in text
    assert "Ckbot" not in text


# -- the generated CANopen services ---------------------------------------------------------------
@needs_fragments
def test_the_generator_writes_the_shipped_dbc():
    result = subprocess.run(
        [sys.executable, "-m", "canbench.tools.dbc_generate", "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert dbc_generate.build() == DBC.read_text()


@needs_fragments
def test_the_generator_check_fails_on_a_stale_dbc(tmp_path, monkeypatch, capsys):
    stale = tmp_path / "canbench.dbc"
    stale.write_text(DBC.read_text().replace("Heartbeat_2", "Heartbeat_two"))
    monkeypatch.setattr(dbc_generate, "OUTPUT", stale)
    assert dbc_generate.main(["--check"]) == 1
    assert "out of date" in capsys.readouterr().err
    assert dbc_generate.main([]) == 0 and stale.read_text() == DBC.read_text()


def test_every_node_id_has_its_canopen_services(db):
    assert db.get_message_by_frame_id(0x000).name == "NMT"
    assert db.get_message_by_frame_id(0x080).name == "SYNC"
    for n in CKBOT_NODES:
        for name, cob in (
            ("Emcy", 0x080),
            ("Heartbeat", 0x700),
            ("SdoRequest", 0x600),
            ("SdoResponse", 0x580),
            ("CkbotStatus", 0x380),
        ):
            assert db.get_message_by_name(f"{name}_{n}").frame_id == cob + n
        assert db.get_message_by_name(f"CkbotCommand_{n}").frame_id == 0x100 + n
    assert db.get_message_by_frame_id(0x020).name == "DemoSensor"  # clear of every module id


def _signals(db, can_id, data):
    return decode_frame(
        db, can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
    ).signals


def test_a_drive_heartbeat_and_a_ckbot_heartbeat_share_one_message(db):
    message = db.get_message_by_frame_id(0x701)
    assert message.length == ckbot.HEARTBEAT.size
    assert message.dbc.attributes[MIN_LENGTH_ATTRIBUTE].value == 1
    assert _signals(db, 0x701, b"\x05") == {"NmtState": "OPERATIONAL"}  # a drive's
    module = ckbot.HEARTBEAT.pack(ckbot.NmtState.OPERATIONAL, ckbot.ModuleType.WHEEL, 0x04)
    expected = {"NmtState": "OPERATIONAL", "ModuleType": "WHEEL", "Errors": 4}
    assert _signals(db, 0x701, module) == expected
    # a CKBot-only id has no 1-byte sender, and DemoSensor none at all: short there is malformed
    assert _signals(db, 0x705, b"\x05") is None
    assert _signals(db, 0x020, b"\x01") is None


def test_the_emcy_layouts_of_drive_and_module_decode(db):
    drive = EMCY_FRAME.pack(0x2310, 0x03, 2, -150, 1234)
    assert db.decode_message(0x082, drive) == {
        "ErrorCode": 0x2310,
        "ErrorRegister": 0x03,
        "FaultSource": 2,
        "Detail": -150,
        "TimeMs": 1234,
    }
    module = ckbot.emcy_payload(ckbot.EmcyCode.SENSOR, ckbot.ERROR_REGISTER_GENERIC, b"\x02")
    decoded = db.decode_message(0x09F, module)
    assert (decoded["ErrorCode"], decoded["FaultSource"]) == (ckbot.EmcyCode.SENSOR, 2)
