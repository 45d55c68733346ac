"""DBC-driven checks of a wire (CANoe-style cycle-time, stop, id and range checks): the engine on
hand-made frames, every bench's own traffic against its DBC, and the pytest plugin's
`canbench_checks` failing a test whose drive was reconfigured by SDO during the run."""

from __future__ import annotations

import can
import cantools
import pytest

from canbench.pytest_plugin.bench import Bench
from canbench.tools.dbc_checks import DbcChecks, WireChecks
from canbench.tools.dbc_cycles import SEND_TYPES
from canbench.tools.decode import bench_dbc_path, load_dbc

pytest_plugins = ["pytester"]

DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 16 Fast: 2 A
 SG_ Speed : 0|16@1- (0.5,0) [-100|100] "rpm" A
BO_ 17 Status: 1 A
 SG_ Mode : 0|8@1+ (1,0) [0|3] "" A
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "GenMsgSendType" ENUM {SEND_TYPES};
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "GenMsgSendType" "Spontaneous";
BA_ "GenMsgCycleTime" BO_ 16 10;
BA_ "GenMsgSendType" BO_ 16 0;
BA_ "GenMsgCycleTime" BO_ 17 100;
BA_ "GenMsgSendType" BO_ 17 4;
"""


@pytest.fixture(scope="module")
def db():
    enum = ",".join(f'"{t}"' for t in SEND_TYPES)
    return cantools.database.load_string(DBC.replace("{SEND_TYPES}", enum), "dbc", strict=True)


def frame(t_s: float, frame_id: int = 16, data: bytes = b"\x00\x00") -> can.Message:
    return can.Message(timestamp=t_s, arbitration_id=frame_id, data=data, is_extended_id=False)


def run(db, frames, end_s: float, **options):
    checks = DbcChecks(db, **options)
    for msg in frames:
        checks.feed(msg)
    return checks.finish(end_s)


def test_a_steady_cycle_within_the_tolerance_passes(db):
    jittered = [frame(0.01 * k + (0.0005 if k % 2 else 0.0)) for k in range(50)]
    assert run(db, jittered, end_s=0.495) == []


def test_a_late_frame_is_a_too_long_cycle_with_its_measured_period(db):
    frames = [frame(0.0), frame(0.01), frame(0.025), frame(0.035)]
    (violation,) = run(db, frames, end_s=0.04)
    assert violation.kind == "cycle too long" and violation.message == "Fast"
    assert violation.time_s == 0.025 and "period 15.000 ms" in violation.detail
    assert len(violation.before) == 3 and len(violation.after) == 1  # the frames around it


def test_an_early_frame_fails_a_cyclic_message_only(db):
    early = [frame(0.0), frame(0.005)]
    assert [v.kind for v in run(db, early, end_s=0.005)] == ["cycle too short"]
    status = [frame(0.0, 17, b"\x01"), frame(0.02, 17, b"\x02")]  # cyclic and on change
    assert run(db, status, end_s=0.02) == []


def test_a_message_that_stops_is_found_at_the_end(db):
    (violation,) = run(db, [frame(0.0), frame(0.01)], end_s=0.5)
    assert violation.kind == "stopped" and violation.time_s == pytest.approx(0.021)


def test_unknown_ids_malformed_payloads_and_out_of_range_signals(db):
    frames = [frame(0.0, 0x123), frame(0.001, 17, b""), frame(0.002, 16, b"\x00\x01")]
    kinds = [(v.kind, v.message) for v in run(db, frames, end_s=0.002)]
    assert kinds == [("unknown id", "0x123"), ("malformed", "Status"), ("out of range", "Fast")]
    assert "Speed = 128.0 rpm" in run(db, frames[2:], end_s=0.002)[0].detail


def test_ignore_tolerance_and_period_overrides(db):
    slow = [frame(0.02 * k) for k in range(10)]
    assert run(db, slow, end_s=0.18, ignore=["Fast"]) == []
    assert run(db, slow, end_s=0.18, periods_s={"Fast": 0.02}) == []
    assert run(db, slow, end_s=0.18, tolerance=0.5) != []
    with pytest.raises(ValueError, match="no message 'Nope'"):
        DbcChecks(db, periods_s={"Nope": 1.0})


@pytest.mark.parametrize(
    ("bench", "duration_s"),
    [
        ("demo", 1.0),
        ("gripper", 3.0),
        ("edge-roll", 5.0),
        pytest.param(
            "whole-arm",
            3.0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="found by these checks, not explained yet: the CKBot modules' status "
                "TPDO (event timer 20 ms) comes 11.6 ms late twice in the first 0.4 s of the "
                "whole-arm bench (at 0.09 s and 0.35 s, all six modules at once), then catches "
                "up; the whole-arm issue (21) is where it is settled",
            ),
        ),
    ],
)
def test_every_bench_sends_what_its_dbc_declares(bench, duration_s):
    """The shipped DBCs' GenMsgCycleTime and ranges are those the benches' firmware keeps."""
    db = load_dbc(bench_dbc_path(bench))
    with Bench.assemble(bench, seed=0) as b:
        checks = WireChecks(b.wire, db)
        tool = b.bus("tool")
        b.run_for(duration_s)
        assert checks.finish() == [], checks.checks.summary()
        assert checks.checks.frames > 100
        stamps: dict[int, list[float]] = {}
        for msg in iter(lambda: tool.recv(0), None):
            stamps.setdefault(msg.arbitration_id, []).append(msg.timestamp)
    for frame_id, times in stamps.items():
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        if len(gaps) >= 5 and max(gaps) < 1.2 * min(gaps):  # it is periodic: the DBC says so
            message = db.get_message_by_frame_id(frame_id)
            assert message.cycle_time, f"{message.name} is periodic, its DBC has no cycle time"


RECONFIGURED = """
import can
import pytest

# CiA 301: a PDO's transmission type changes while the PDO is invalid (0x1800:01 bit 31)
TPDO1_EVERY_2ND_SYNC = [
    bytes([0x23, 0x00, 0x18, 0x01, 0x82, 0x01, 0x00, 0x80]),  # COB-ID 0x182, invalid
    bytes([0x2F, 0x00, 0x18, 0x02, 0x02, 0x00, 0x00, 0x00]),  # every 2nd SYNC
    bytes([0x23, 0x00, 0x18, 0x01, 0x82, 0x01, 0x00, 0x00]),  # valid again
]


@pytest.fixture
def left_drive(canbench_bench, canbench_faults, canbench_checks):
    \"\"\"The gripper's left drive with the test as its CANopen master (the supervisor held in
    reset): NMT start, SYNC every 5 ms, the wire checked against the gripper's DBC.\"\"\"
    bench = canbench_bench("gripper")
    canbench_faults.inject("hold-reset:supervisor")
    canbench_checks(bench)
    master = bench.bus("master", can_filters=[{"can_id": 0x582, "can_mask": 0x7FF}])
    master.send(can.Message(arbitration_id=0x000, data=[0x01, 2], is_extended_id=False))
    master.send_periodic(can.Message(arbitration_id=0x080, is_extended_id=False), 0.005)
    bench.run_for(0.5)
    return bench, master


def test_a_drive_whose_tpdo_slows_down(left_drive):
    bench, master = left_drive
    for request in TPDO1_EVERY_2ND_SYNC:
        master.send(can.Message(arbitration_id=0x602, data=request, is_extended_id=False))
        assert master.recv(0.01).data[0] == 0x60  # written
    bench.run_for(0.2)


def test_the_same_drive_untouched(left_drive):
    bench, _ = left_drive
    bench.run_for(0.2)
"""


def test_canbench_checks_fails_a_test_whose_tpdo_period_changed_by_sdo(pytester):
    pytester.makepyfile(test_reconfigured=RECONFIGURED)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(
        [
            "*canbench_checks: cycle too long at 0.51* s: DRIVE_LEFT_TPDO1: period 10.000 ms, "
            "DBC 5 ms +-10%*",
            "*frames around it:*",
        ]
    )


def test_canbench_check_reads_a_log_against_a_benchs_dbc(tmp_path):
    from hil_tests.test_cli import run

    log = tmp_path / "demo.log"
    run("run", "demo", "--duration", "0.5", "--log", str(log))
    code, text = run("check", str(log), "--bench", "demo")
    assert code == 0 and text.strip().endswith("100 frames, 0 violation(s)")
    code, text = run("check", str(log), "--bench", "gripper")
    assert code == 1 and text.startswith("unknown id at ") and ": 0x20: not in the DBC" in text
    assert run("check", str(log), "--bench", "nope")[0] == 2
    assert run("check", str(log), "--tolerance", "1.5")[0] == 2
