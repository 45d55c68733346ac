"""The whole-arm grasping bench over CAN reproduces seed 001, s.4: the host planner preshapes
the two 3-module CKBot arms into a cage, squeezes with the effector distance decreasing
monotonically, by position commands only, and stops once the joints are still and their torques
pass the threshold; the object ends held in equilibrium. With 13 modules at a high command rate
the 250 kbit/s wire saturates and the result says so."""

from __future__ import annotations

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
from canbench.tools.benches.whole_arm import (
    WholeArmBench,
    check_squeeze_monotonic,
    load_plan,
)
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenario import ScenarioError


def run_bench(layout: str = "two_arms", rate_hz: float = 50.0, seconds: float = 10.0):
    world = World(0)
    bench = WholeArmBench(world, layout=layout, command_rate_hz=rate_hz)
    senders: dict[str, set[int]] = {}

    def tap(event) -> None:
        if event.msg is not None:
            senders.setdefault(event.sender, set()).add(event.msg.arbitration_id)

    bench.wire.add_tap(tap)
    bench.hold_speeds_m_s = []  # the object's speed every 10 ms of the hold phase

    def sample() -> None:
        if bench.planner.phase == "hold":
            bench.hold_speeds_m_s.append(bench.plant.state.object_speed_m_s)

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
    o, e = bench.params.object, bench.params.effector
    assert r["final_effector_distance_m"] == pytest.approx(
        2 * o.circumradius_m + 2 * e.thickness_m, abs=0.002
    )


def test_the_squeeze_closes_the_effectors_monotonically(grasp):
    bench, _ = grasp
    distances = bench.squeeze_distances_m
    assert distances[-1] < distances[0] - 0.005
    assert all(b <= a + 3e-4 for a, b in zip(distances[:-1], distances[1:], strict=True))


def test_joint_torques_pass_the_threshold_and_stay_limited(grasp):
    bench, _ = grasp
    r = bench.result()
    threshold = r["torque_threshold_nm"]
    for row in bench.planner.arm_torques_nm():  # what the modules reported over CAN
        assert max(abs(t) for t in row) > threshold
    limit_nm = bench.params.servo.gearmotor.torque_limit_nm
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


def test_a_non_monotonic_squeeze_is_refused():
    bench = WholeArmBench(World(0))
    params = bench.params
    bench.close()
    _, waypoints = load_plan("two_arms")
    preshape, squeeze = waypoints[-2].joints_deg, waypoints[-1].joints_deg
    check_squeeze_monotonic(params, preshape, squeeze)
    with pytest.raises(ScenarioError, match="not monotonic"):
        check_squeeze_monotonic(params, squeeze, preshape)  # opening, not squeezing


def test_thirteen_modules_saturate_the_wire_at_a_high_command_rate():
    slow, _ = run_bench("thirteen", 20.0, seconds=1.2)
    slow_bus = slow.result()["bus"]
    world = World(0)
    fast = WholeArmBench(world, layout="thirteen", command_rate_hz=250.0)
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
