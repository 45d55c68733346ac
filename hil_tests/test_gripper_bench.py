"""HIL: the grasp supervisor and three CANopen drives grasping objects on the pymunk plant.

Every frame crosses the simulated wire; the firmware sees the plant only through its HAL pins
(pot, encoders, current sensors, motor terminals), with sensor noise on. The object's pose is
the plant's ground truth, read by the bench only.
"""

from __future__ import annotations

import math

import can
import pytest

from canbench.busdrivers.registry import use_world
from canbench.firmware.supervisor.grasp import Phase, Reason
from canbench.firmware.supervisor.host_interface import (
    GRIPPER_COMMAND_ID,
    Command,
    CommandResult,
)
from canbench.plant.world import World
from canbench.tools.benches.gripper import OBJECTS, GripperScenario
from canbench.tools.benchmarks.grasp_survey import grasp_failures
from canbench.tools.runner import RunOptions, run_scenario

CASES = [
    (obj, pose, 0)
    for obj in ("sphere", "poly12", "poly16", "cube", "bar")
    for pose in (
        "inside",
        "outside",
    )
]
# rollers spun free of the object on the tips, their travel was taken for drawn in, and the
# squeezing grasp that followed pushed the object out
CASES.append(("poly16", "outside", 4))


#: a real grasp failure, reported truthfully (the plant's judge agrees: the object moves), left
#: for the gripper issue: with the supervisor's 0x6072 configuration at boot (one more SDO
#: exchange per drive) the firm outside cube grasp of seed 0 slips out 0.2 s after FIRM and is
#: reported LOST (SLIPPED); without that exchange, or with the older firmware, it holds
KNOWN_FAILURES = {("cube", "outside", 0): "outside cube, seed 0: slips after FIRM (LOST/SLIPPED)"}


def _case(obj: str, pose: str, seed: int):
    reason = KNOWN_FAILURES.get((obj, pose, seed))
    marks = [pytest.mark.xfail(reason=reason, strict=True)] if reason else []
    return pytest.param(obj, pose, seed, marks=marks)


@pytest.mark.parametrize(("obj", "pose", "seed"), [_case(*case) for case in CASES])
def test_grasp_ends_firm_with_the_object_drawn_in(obj, pose, seed):
    summary = run_scenario(
        RunOptions("gripper", duration_s=4.0, seed=seed, params={"object": obj, "pose": pose})
    )
    assert summary["params"]["noise"] is True
    assert grasp_failures(summary["result"], pose) == []


def test_a_perched_object_is_never_firm_and_its_failure_is_true():
    # a sphere started 4 mm further out than the named outside pose: it rests on the upper
    # rollers' tips, and the support torques push it out. The firmware used to say FIRM while
    # the fingers closed to the stop; now the proof under the support torques sees the width
    # fall, and the failure says the object was touched and pushed out
    summary = run_scenario(
        RunOptions(
            "gripper",
            duration_s=4.0,
            params={"object": "sphere", "pose": "outside", "y_mm": 76.0, "hold_s": 2.0},
        )
    )
    r = summary["result"]
    assert (r["phase"], r["reason"]) == ("FAILED", "PUSHED_OUT")
    assert r["firm_grasps"] == 0 and r["firm_proofs_failed"] >= 1
    assert r["grasp_truth"] == "not held" and r["plant_touched"]
    assert r["false_firm"] is False and r["firmware_agrees"] is True


def test_the_summary_carries_the_plants_truth_beside_the_firmwares_phase():
    summary = run_scenario(
        RunOptions("gripper", duration_s=4.0, params={"object": "sphere", "hold_s": 1.0})
    )
    r = summary["result"]
    assert (r["phase"], r["grasp_truth"], r["grasped"], r["false_firm"]) == (
        "FIRM",
        "held",
        True,
        False,
    )
    assert r["truth_while_firm"]["samples"] >= 190  # judged at every SYNC of the 1 s hold
    assert set(r["logic_outside_table"]) >= {"approach speed loop", "roller speed limit"}


def test_the_judge_calls_a_firm_report_on_an_empty_hand_false():
    from canbench.plant.gripper import GripperPlant, ObjectSpec
    from canbench.tools.benches.grasp_judge import ALLOWANCE_S, GraspJudge

    far = ObjectSpec("sphere", size_m=0.05, x_m=0.0, y_m=0.3)  # out of the rollers' reach
    judge = GraspJudge(GripperPlant(obj=far))
    period_s = 0.005
    for k in range(round(ALLOWANCE_S / period_s) + 2):
        judge.judge(k * period_s, firm=True)
    result = judge.result(1.0, firm_now=True)
    assert result["false_firm"] is True and result["grasp_truth"] == "not held"
    assert "no left contact" in result["truth_now"]
    assert result["truth_while_firm"]["lapses"] == result["truth_while_firm"]["samples"]
    assert result["touched"] is False


def _bench(**params) -> tuple[World, GripperScenario]:
    world = World(seed=0)
    with use_world(world):
        return world, GripperScenario(world, params)


def _run_until_firm(world: World, bench: GripperScenario, timeout_s: float = 4.0) -> None:
    assert world.kernel.run_until(lambda: bool(bench.host.firm_s), timeout_s)


def test_drive_heartbeat_loss_releases_the_grasp_and_says_why():
    world, bench = _bench(object="sphere", pose="inside")
    try:
        _run_until_firm(world, bench)
        world.kernel.run_for(0.2)
        plant = bench.plant.mechanics
        assert plant.squeeze_motor.state.current_a > 0.2  # squeezing: ~0.12 N m support torque
        lost_at_s = world.kernel.now_s
        bench.drives["left"].hold_in_reset()  # the left drive dies: no more heartbeats
        world.kernel.run_for(0.4)
        status = bench.host.status
        assert Phase(status["Phase"]) is Phase.FAULT
        assert Reason(status["Reason"]) is Reason.HEARTBEAT_LOST
        assert status["FaultNode"] == 2  # the left roller drive
        fault_s = next(t for t, s in bench.host.status_log if s["Phase"] == Phase.FAULT)
        timeout_s = bench.supervisor_config.bus.drive_heartbeat_timeout_s
        heartbeat_s = bench.supervisor_config.bus.heartbeat_period_s
        assert fault_s - lost_at_s <= timeout_s + heartbeat_s + 0.02
        # released safely: the surviving drives were disabled, their motors carry no torque
        assert abs(plant.squeeze_motor.state.current_a) < 0.05
        assert abs(plant.right_motor.state.current_a) < 0.05
        # commanded torques on GripperTorques are zero too
        assert bench.host.torques["SqueezeTorque"] == 0
        assert bench.host.torques["RightTorque"] == 0
        # no new grasp while a drive is missing
        bench.host.send(Command.GRASP)
        world.kernel.run_for(0.1)
        assert bench.host.status["CommandResult"] == CommandResult.REJECTED_STATE
        assert Phase(bench.host.status["Phase"]) is Phase.FAULT
    finally:
        bench.close()


@pytest.mark.parametrize(
    ("payload", "result"),
    [
        (bytes([9, 41, 0, 0]), CommandResult.REJECTED_UNKNOWN),  # no command 9
        (bytes([1, 41, 0xFF, 0xFF]), CommandResult.REJECTED_RANGE),  # 65.5 N m squeeze limit
        (bytes([1, 41]), CommandResult.REJECTED_MALFORMED),  # too short
    ],
)
def test_bad_host_commands_get_a_rejected_status_not_a_crash(payload, result):
    world, bench = _bench(object="sphere", pose="inside")
    try:
        _run_until_firm(world, bench)
        bench.host.send_raw(payload)
        world.kernel.run_for(0.05)
        status = bench.host.status
        assert status["CommandResult"] == result
        assert status["CommandSequence"] == 41
        assert Phase(status["Phase"]) is Phase.FIRM  # the grasp goes on
        assert bench.supervisor.resets == []
    finally:
        bench.close()


def test_release_opens_the_hand_and_the_soak_cycle_grasps_again():
    world, bench = _bench(object="poly12", pose="inside", cycle_period_s=0.3)
    try:
        world.kernel.run_until(lambda: len(bench.host.firm_s) >= 2, 6.0)
        assert bench.host.released >= 1
        opened = [s for s in bench.samples if s[9] == Phase.RELEASING]
        assert opened and max(s[1] for s in opened) > 0.09  # the hand opened to ~full width
        assert len(bench.host.firm_s) >= 2
    finally:
        bench.close()


def test_the_bench_declares_its_fault_targets_and_named_poses():
    world, bench = _bench(object="cube", pose="outside")
    try:
        targets = bench.fault_targets()
        assert set(targets["nodes"]) >= {"supervisor", "drive_squeeze", "drive_left", "drive_right"}
        assert set(targets["sensors"]) >= {"pot", "left_encoder", "right_encoder"}
        assert targets["wires"]["can0"].bitrate_bps == 1_000_000
        # "outside": the lowest point of the object is above the upper rollers' centres
        x, y, _ = bench.plant.mechanics.object_pose()
        lowest = min(py for _px, py in bench.spec.polygon_m())
        assert y + lowest > 0.055 and not math.isclose(x, 0.0)
        assert set(OBJECTS) == {"sphere", "poly12", "poly16", "cube", "cone", "bar"}
    finally:
        bench.close()


def test_unknown_object_is_a_clear_error():
    from canbench.tools.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="object"):
        _bench(object="teapot")


def test_host_frames_are_the_dbcs():
    _world, bench = _bench()
    try:
        msg = can.Message(
            arbitration_id=GRIPPER_COMMAND_ID, data=bench.host.host.encode_command(1, 7)
        )
        decoded = bench.host.host.decode_command(msg)
        assert decoded.command is Command.GRASP and decoded.sequence == 7
    finally:
        bench.close()


GOOD_RESULT = {
    "phase": "FIRM",
    "reason": "NONE",
    "grasped": True,
    "dropped": False,
    "grasp_type": "squeezing",
    "time_to_firm_grasp_s": 1.3,
    "start_offset_mm": 12.0,
    "object_offset_mm": 3.0,
    "object_pose_mm": [0.4, 43.0],
    "contacts": ["left_upper", "right_upper"],
    "opening_width_mm": 40.0,
    "peak_squeeze_torque_nm": 0.3,
    "iterations": 12,
    "rejected_frames": {"squeeze": 0},
}


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"phase": "FAILED", "reason": "NO_OBJECT"}, "phase FAILED"),
        ({"dropped": True}, "dropped=True"),
        ({"grasp_type": "acquisitive"}, "grasp type"),
        ({"time_to_firm_grasp_s": None}, "time to firm"),
        ({"object_offset_mm": 11.5}, "offset"),
        ({"object_pose_mm": [2.5, 43.0]}, "x 2.5"),
        ({"object_pose_mm": [0.0, 66.0]}, "y 66.0"),
        ({"contacts": ["left_upper"]}, "no right contact"),
        ({"opening_width_mm": 4.0}, "opening"),
        ({"peak_squeeze_torque_nm": 1.5}, "peak squeeze"),
        ({"iterations": 0}, "never iterated"),
        ({"rejected_frames": {"squeeze": 2}}, "rejected frames"),
    ],
)
def test_grasp_failures_name_each_broken_check(change, reason):
    assert grasp_failures(GOOD_RESULT, "inside") == []
    why = grasp_failures({**GOOD_RESULT, **change}, "inside")
    assert len(why) >= 1 and any(reason in w for w in why), why


def test_grasp_survey_runs_cases_and_exits_nonzero_on_a_failure(capsys):
    from canbench.tools.benchmarks.grasp_survey import main

    one_case = ["--seeds", "0", "--objects", "sphere", "--poses", "inside", "--executor", "serial"]
    assert main(one_case) == 0
    assert "sphere   inside     1/1" in capsys.readouterr().out
    # an object far beyond the rollers' reach is never grasped: the survey says so
    code = main([*one_case, "--set", "y_mm=90"])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAIL sphere inside seed 0: phase" in out
    assert "total 0/1 (y_mm=90;" in out


@pytest.mark.parametrize("setting", ["bogus=1", "plant_rate_hz=fast", "object=teapot"])
def test_grasp_survey_refuses_a_bad_setting_with_a_message(setting, capsys):
    from canbench.tools.benchmarks.grasp_survey import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--seeds", "0", "--objects", "sphere", "--poses", "inside", "--set", setting])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
