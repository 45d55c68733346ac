"""The C CKBot modules in the benches: `--set module_firmware=c` reaches the Python modules'
outcomes, and a C run's log is byte-identical run after run.

The C module is built once per session into the session's folder (not the user's cache).
"""

from __future__ import annotations

import pytest

from canbench.tools.runner import RunOptions, run_scenario

PAPER_DISTANCE_M = 15.9


@pytest.fixture(scope="module", autouse=True)
def c_module_build(canbench_c_firmware, tmp_path_factory):
    from canbench.firmware import ckbot_c

    canbench_c_firmware(ckbot_c.sources())  # skips without a C compiler
    patch = pytest.MonkeyPatch()
    patch.setenv(ckbot_c.CACHE_ENV, str(tmp_path_factory.mktemp("ckbot_c_cache")))
    yield
    patch.undo()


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
