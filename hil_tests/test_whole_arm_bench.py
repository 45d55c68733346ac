"""The whole-arm grasping bench over CAN reproduces seed 001, s.4: the host follows the plan
of the whole-arm planner (restraint analysis, IK preshape, squeeze along eta), preshapes the two
3-module CKBot arms into a cage, squeezes with the effector distance decreasing monotonically,
by position commands only, and stops once the joints are still and their torques pass the
planned thresholds; the object ends held in equilibrium. An object moved away before the squeeze
ends as "no contact". With 13 modules at a high command rate the 250 kbit/s wire saturates and
the result says so."""

from __future__ import annotations

import json
import math
import statistics

import pytest

from canbench.firmware.ckbot.protocol import (
    COMMAND_BASE,
    HEARTBEAT_BASE,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    STATUS_BASE,
)
from canbench.plant.world import World
from canbench.tools.benches.whole_arm import WholeArmScenario
from canbench.tools.benches.whole_arm_host import Motion, check_squeeze_monotonic
from canbench.tools.cli import main
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenario import ScenarioError


def run_bench(
    layout: str = "two_arms",
    rate_hz: float = 50.0,
    seconds: float = 10.0,
    seed: int = 0,
    faults: tuple[str, ...] = (),
    **objects,
):
    world = World(seed)
    bench = WholeArmScenario(world, {"layout": layout, "command_rate_hz": rate_hz, **objects})
    if faults:
        from canbench.tools.faults import FaultInjector

        FaultInjector(world.kernel, bench.fault_targets()).inject_all(faults)
    senders: dict[str, set[int]] = {}

    def tap(event) -> None:
        if event.msg is not None:
            senders.setdefault(event.sender, set()).add(event.msg.arbitration_id)

    bench.wire.add_tap(tap)
    bench.hold_speeds_m_s = []  # the object's speed every 10 ms of the hold phase
    bench.hold_xy_m = []  # and its position

    def sample() -> None:
        if bench.planner.phase == "hold":
            bench.hold_speeds_m_s.append(bench.plant.state.object_speed_m_s)
            bench.hold_xy_m.append(bench.plant.state.object_pose[:2])

    world.kernel.every(0.01, sample, name="test.hold_speed")
    world.kernel.run_until(bench.finished, seconds)
    bench.close()
    return bench, senders


@pytest.fixture(scope="module")
def grasp():
    return run_bench()


def test_the_planner_terminates_on_stillness_and_torque(grasp):
    bench, _ = grasp
    r = bench.result()
    assert r["termination"] == "stopped moving with joint torques above the threshold"
    phases = [name for _, name in r["phases"]]
    assert phases == ["discover", "configure", "preshape", "squeeze", "settle", "hold"]
    assert r["terminated_at_s"] < 6.0


def test_the_object_ends_held_in_equilibrium(grasp):
    bench, _ = grasp
    r = bench.result()
    state = bench.plant.state
    assert r["object_held"] and not r["object_escaped"] and r["object_caged"]
    assert all(state.effector_contacts)
    # at rest: the contacts' solver jitter gives the held object brief twitches of a few mm/s
    # (before and after the CANopen stack change alike), so the median over the hold is judged
    assert statistics.median(bench.hold_speeds_m_s) < 1e-3
    assert abs(state.object_angular_speed_rad_s) < 0.05
    assert r["object_offset_m"] < 0.015
    # vertex to vertex of the hexagon plus the two effector walls
    o, e = bench.config.object, bench.config.effector
    assert r["final_effector_distance_m"] == pytest.approx(
        2 * o.circumradius_m + 2 * e.thickness_m, abs=0.002
    )


def test_the_squeeze_closes_the_effectors_monotonically(grasp):
    bench, _ = grasp
    distances = bench.squeeze_distances_m
    # from the cage's middle to contact: the plan's preshape gap less its contact gap (5 mm)
    closed_m = bench.plan["preshape_gap_m"] - bench.plan["contact_gap_m"]
    assert distances[0] - distances[-1] == pytest.approx(closed_m, abs=1.5e-3)
    assert all(b <= a + 3e-4 for a, b in zip(distances[:-1], distances[1:], strict=True))


def test_joint_torques_pass_the_threshold_and_stay_limited(grasp):
    bench, _ = grasp
    r = bench.result()
    thresholds = r["torque_thresholds_nm"]
    assert thresholds == [max(t) for t in bench.plan["thresholds_nm"]]  # from the planned squeeze
    for row, threshold in zip(bench.planner.arm_torques_nm(), thresholds, strict=True):
        assert max(abs(t) for t in row) > threshold  # what the modules reported over CAN
    limit_nm = bench.config.servo.gearmotor.torque_limit_nm
    assert all(abs(t) <= limit_nm + 1e-9 for t in r["joint_torques_nm"])
    reported = r["reported_torques_nm"]
    truth = r["joint_torques_nm"]
    assert reported == pytest.approx(truth, abs=0.1)  # current sense agrees with the plant


def test_position_commands_only(grasp):
    bench, senders = grasp
    ids = bench.planner.node_ids
    allowed = {COMMAND_BASE + n for n in ids} | {SDO_REQUEST_BASE + n for n in ids}
    assert senders["planner"] <= allowed
    assert {COMMAND_BASE + n for n in ids} <= senders["planner"]
    module = senders["module2"]
    assert module <= {HEARTBEAT_BASE + 2, STATUS_BASE + 2, SDO_RESPONSE_BASE + 2}
    assert all(v == 0 for v in bench.result()["rejected_frames"].values())


def test_the_squeeze_is_monotonic_on_the_reported_joints(grasp):
    """The host's own check: the effector distance through the forward kinematics of the
    joint positions the modules reported never rises by more than the pot noise allows."""
    bench, _ = grasp
    measured = bench.result()["squeeze_measured"]
    assert measured["samples"] > 20 and measured["monotonic"]
    assert measured["end_m"] < measured["start_m"] - 0.005


def test_a_non_monotonic_squeeze_is_refused(grasp):
    bench, _ = grasp
    squeeze = bench.planner.motions[-1]
    check_squeeze_monotonic(bench.config, squeeze)
    opening = Motion("open", "squeeze", 1.0, squeeze.joints_deg[::-1])
    with pytest.raises(ScenarioError, match="not monotonic"):
        check_squeeze_monotonic(bench.config, opening)


@pytest.mark.parametrize(
    ("seed", "objects"),
    [
        (1, {"object": "square"}),
        (2, {"object": "triangle", "object_angle_deg": 90.0}),
        (3, {"object": "hexagon", "object_y_mm": 10.0, "object_angle_deg": 5.0}),
    ],
)
def test_other_objects_and_poses_are_planned_and_held(seed, objects):
    """Plant truth: every effector on the object, the object at rest (under 1 mm/s over the
    0.5 s hold: it moves less than 0.5 mm; the contact solver's twitches, as in the fixture's
    run, have no net motion), the true effector distance never rising through the squeeze."""
    bench, _ = run_bench(seed=seed, **objects)
    r = bench.result()
    assert r["planned"] and r["termination"].startswith("stopped moving")
    assert all(bench.plant.state.effector_contacts) and r["object_held"]
    assert statistics.median(bench.hold_speeds_m_s) < 1e-3
    assert math.dist(bench.hold_xy_m[0], bench.hold_xy_m[-1]) < 0.5e-3
    d = bench.squeeze_distances_m
    assert all(b <= a + 3e-4 for a, b in zip(d[:-1], d[1:], strict=True))


def pushed_before_squeeze_m(bench) -> float:
    """Plant truth: how far the object moved from its placement before the squeeze began."""
    px, py = bench.config.placement.x_m, bench.config.placement.y_m
    return max(
        math.hypot(x - px, y - py)
        for _t, _d, (x, y), phase in bench.trace
        if phase in ("discover", "configure", "preshape")
    )


@pytest.mark.xfail(
    strict=True,
    reason="the planner checks links, not the effector arcs, on the joint-space line to the "
    "approach: the arcs sweep these objects 1.5-2.6 cm before the cage (a known failure)",
)
@pytest.mark.parametrize(
    ("seed", "objects"),
    [
        (0, {"object": "hexagon"}),
        (1, {"object": "square"}),
        (2, {"object": "triangle", "object_angle_deg": 90.0}),
    ],
)
def test_the_preshape_leaves_the_object_where_it_was(seed, objects):
    bench, _ = run_bench(seed=seed, **objects)
    assert pushed_before_squeeze_m(bench) < 0.002


def test_an_object_moved_away_before_the_squeeze_ends_as_no_contact():
    """displace:object@2.0: 150 mm up, out of the cage, while the arms approach it. The arms
    reach the squeeze's end untouched, still, with torques under the planned thresholds."""
    bench, _ = run_bench(faults=("displace:object@2.0:dy=150",))
    r = bench.result()
    assert r["termination"].startswith("no contact")
    assert not r["object_held"] and not any(bench.plant.state.effector_contacts)


def test_a_cage_out_of_reach_is_a_planning_failure():
    with pytest.raises(ScenarioError, match="planning failure"):
        WholeArmScenario(World(0), {"object": "triangle"})  # no vertex pair along the arms
    with pytest.raises(ScenarioError, match="no planned cage"):
        WholeArmScenario(World(0), {"layout": "thirteen", "object": "square"})


def test_a_written_plan_runs_from_the_command_line(tmp_path):
    plan = tmp_path / "plan.json"
    summary = tmp_path / "summary.json"
    args = ["plan", "whole-arm", "--object", "square"]
    assert main([*args, "--json", str(plan)]) == 0
    code = main(
        ["run", "whole-arm", "--set", f"plan={plan}", "--duration", "8", "--summary", str(summary)]
    )
    assert code == 0
    result = json.loads(summary.read_text())["result"]
    assert result["object_held"] and result["planned"]
    assert result["contact_pair"] == json.loads(plan.read_text())["contact_pair"]["features"]
    other = json.loads(plan.read_text())
    other["layout"] = "thirteen"
    plan.write_text(json.dumps(other))
    assert main(["run", "whole-arm", "--set", f"plan={plan}", "--duration", "1"]) == 2


def test_thirteen_modules_saturate_the_wire_at_a_high_command_rate():
    slow, _ = run_bench("thirteen", 20.0, seconds=1.2)
    slow_bus = slow.result()["bus"]
    world = World(0)
    fast = WholeArmScenario(world, {"layout": "thirteen", "command_rate_hz": 250.0})
    world.kernel.run_for(1.2)
    fast_bus = fast.result()["bus"]
    starved_status = fast.stats.per_id_frames.get(STATUS_BASE + 13, 0)
    world.kernel.run_until(fast.finished, 3.0)
    fast.close()
    assert slow.result()["modules"] == 13
    assert not slow_bus["saturated"] and slow_bus["peak_load"] < 0.5
    assert fast_bus["saturated"] and fast_bus["peak_load"] > 0.95
    assert fast_bus["bus_load"] > 2 * slow_bus["bus_load"]
    # the planner's commands win arbitration; the modules' status reports starve
    assert slow_bus["status_delivered"] > 0.9
    assert fast_bus["status_delivered"] < 0.75
    assert starved_status < 10  # module 13's, the lowest priority of them: 50 were due
    # and the heartbeats, lower still: the cluster drops the modules, the planner stops
    assert fast.result()["termination"].startswith("modules dropped by the cluster")
    assert not fast.result()["object_held"]
    assert slow.result()["modules_dropped"] == []


def test_the_scenario_runs_from_the_runner_and_plots(tmp_path):
    plot = tmp_path / "whole_arm.png"
    summary = run_scenario(RunOptions("whole-arm", plot_path=plot))
    result = summary["result"]
    assert result["object_held"] and summary["sim_s"] < 6.0
    assert summary["bus"]["bitrate_bps"] == 250_000
    assert 0.0 < result["bus"]["bus_load"] < 0.5
    assert plot.stat().st_size > 10_000
