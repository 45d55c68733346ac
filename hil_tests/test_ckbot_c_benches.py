"""The C CKBot modules in the benches: `--set module_firmware=c` reaches the Python modules'
outcomes, and a C run's log is byte-identical run after run.

The C module is built once per session into the session's folder (not the user's cache).
"""

from __future__ import annotations

import pytest

from canbench.tools.runner import RunOptions, run_scenario
from hil_tests.ckbot_c_build import c_module_build  # noqa: F401 (autouse)

PAPER_DISTANCE_M = 15.9


def run(scenario: str, firmware: str, tmp_path, seed: int = 0, **params) -> dict:
    log = tmp_path / f"{scenario}-{firmware}-{seed}-{len(list(tmp_path.iterdir()))}.log"
    summary = run_scenario(
        RunOptions(
            scenario,
            seed=seed,
            params={"module_firmware": firmware, **{k: str(v) for k, v in params.items()}},
            log_path=log,
        )
    )
    summary["log_bytes"] = log.read_bytes()
    return summary


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edge_roll_loses_the_object_at_the_same_distance(tmp_path, seed):
    """Steering off: the object slides out at a distance that depends on every wheel frame."""
    python = run("edge-roll", "python", tmp_path, seed, steering="off")
    c = run("edge-roll", "c", tmp_path, seed, steering="off")
    assert c["result"]["object_kept"] is python["result"]["object_kept"] is False
    assert c["result"]["lost_at_distance_m"] == python["result"]["lost_at_distance_m"]
    assert c["log_bytes"] == python["log_bytes"]


def test_edge_roll_with_c_modules_keeps_the_object_for_two_laps(tmp_path):
    result = run("edge-roll", "c", tmp_path, 0)["result"]
    assert result["object_kept"]
    assert result["distance_with_object_m"] >= PAPER_DISTANCE_M - 0.01


def test_whole_arm_with_c_modules_grasps_as_the_python_modules(tmp_path):
    python = run("whole-arm", "python", tmp_path)
    c = run("whole-arm", "c", tmp_path)
    outcome = ("phases", "termination", "object_held", "object_caged", "joint_torques_nm")
    assert python["result"]["object_held"]
    assert {k: c["result"][k] for k in outcome} == {k: python["result"][k] for k in outcome}
    assert c["log_bytes"] == python["log_bytes"]


def test_two_runs_with_c_firmware_write_the_same_bytes(tmp_path):
    first = run("whole-arm", "c", tmp_path, 3)
    second = run("whole-arm", "c", tmp_path, 3)
    assert first["log_bytes"] == second["log_bytes"] and len(first["log_bytes"]) > 10_000


#: the fault matrix's rows a CKBot module is a target of (docs/FAULTS.md), on the edge-roll bench
CKBOT_FAULTS = [
    "sensor:pot3:open@1.5",
    "sensor:pot3:noisy@1.5",
    "reset:module3@1.5",
    "brown-out:module1@1.2:for=0.3",
    "hold-reset:module2@1.0:for=0.5",
    "overrun:module3:by=0.012@1.0:for=0.5",
    "drift:module1:ppm=200",
]


@pytest.mark.parametrize("fault", CKBOT_FAULTS)
def test_a_fault_matrix_row_gives_the_c_module_the_reference_frames(tmp_path, fault):
    logs = []
    for firmware in ("python", "c"):
        options = RunOptions(
            "edge-roll",
            duration_s=3.0,
            params={"module_firmware": firmware},
            faults=(fault,),
            log_path=tmp_path / f"{firmware}.log",
        )
        run_scenario(options)
        logs.append((tmp_path / f"{firmware}.log").read_bytes())
    assert logs[0] == logs[1]


def test_a_pot_fault_on_the_c_module_is_reported_as_the_matrix_says(tmp_path):
    import can

    log = tmp_path / "pot.log"
    run_scenario(
        RunOptions(
            "edge-roll",
            duration_s=3.0,
            params={"module_firmware": "c"},
            faults=("sensor:pot3:open@1.5",),
            log_path=log,
        )
    )
    frames = list(can.LogReader(str(log)))
    emcy = [m for m in frames if m.arbitration_id == 0x083 and m.data[:2] == b"\x00\x73"]
    assert emcy and emcy[0].timestamp - frames[0].timestamp < 1.5 + 0.5
    assert emcy[0].data[3] == 0x01  # source: the pot-open flag
    beats = [m for m in frames if m.arbitration_id == 0x703 and m.timestamp > emcy[0].timestamp]
    assert beats and all(m.data[2] & 0x01 for m in beats)  # the error flag in the heartbeat
