"""The edge-rolling bench over CAN (seed 000, s.VI-B): with the integral steering on, the CKBot
robot rolls the object around the 2.4 m x 1.55 m square at least twice (15.9 m) with the axial
error inside the planner's band; with steering off the object slides out of that band at the
helical rate. The paper lost it after 10 s and 0.3 m; here the band the planner gives is
+-9 cm, so at 3 deg misalignment it takes metres (README, Limits)."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest

from canbench.firmware.ckbot.edge_steering import MOCAP_ID, STEERING_STATE_ID
from canbench.firmware.ckbot.protocol import COMMAND_BASE
from canbench.plant.can.stats import BusStatistics
from canbench.plant.world import World
from canbench.tools.benches.edge_roll import ARM_ID, LEFT_ID, RIGHT_ID, EdgeRollScenario
from canbench.tools.runner import RunOptions, run_scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER_DISTANCE_M = 15.9
ARM_LIMIT_DEG = 17.0


def run_bench(steering: bool, seed: int = 0, timeout_s: float = 600.0):
    world = World(seed)
    bench = EdgeRollScenario(world, {"steering": steering})
    stats = BusStatistics.attach(bench.wire)
    frames: list = []
    bench.wire.add_tap(lambda event: frames.append(event.msg) if event.msg is not None else None)
    world.kernel.run_until(bench.finished, timeout_s)
    bench.close()
    return bench, stats, frames, world


@pytest.fixture(scope="module")
def steering_on():
    return run_bench(True)


@pytest.fixture(scope="module")
def steering_off():
    return run_bench(False)


def test_steering_on_keeps_the_object_for_two_laps(steering_on):
    bench, _, _, _ = steering_on
    r = bench.result()
    assert r["object_kept"] and r["lost_at_s"] is None
    assert r["distance_with_object_m"] >= PAPER_DISTANCE_M - 0.01
    assert r["laps_with_object"] > 2.0
    assert r["object_perimeters"] > 260  # seed 000: 265 perimeters of the 9.5 mm object
    assert r["driver_done"]


def test_the_bench_takes_its_grasp_from_the_planner(steering_on):
    bench, _, _, _ = steering_on
    g = bench.grasp
    assert g.secure and g.h_min_m < g.h0_m < g.h_max_m
    assert g.phi_lb_rad < g.phi_rad <= g.phi_roll_rad
    assert bench.steering_params.h0_m == g.h0_m  # firmware: through its parameters
    assert bench.result()["grasp"]["h0_m"] == round(g.h0_m, 4)


def test_steering_on_bounds_the_axial_error(steering_on):
    bench, _, _, _ = steering_on
    g = bench.grasp
    peak_m = bench.peak_error_m
    assert peak_m < 0.5 * min(g.h0_m - g.h_min_m, g.h_max_m - g.h0_m)
    # bounded, not shrinking to nothing: the disturbances keep the loop working all the way
    late = [abs(p.h_error_m) for p in bench.trace if p.time_s > 300.0]
    assert max(late) > 0.001
    # the arm really steers, and within the paper's +-17 degrees
    arm = [p.arm_deg for p in bench.trace]
    assert max(abs(a) for a in arm) > 2.0
    assert max(abs(a) for a in arm) <= ARM_LIMIT_DEG + 0.5


def test_steering_on_follows_the_square(steering_on):
    bench, _, _, _ = steering_on
    xs = [p.x_m for p in bench.trace]
    ys = [p.y_m for p in bench.trace]
    r = bench.config.path.turn_radius_m
    assert max(xs) - min(xs) == pytest.approx(bench.config.path.width_m, abs=0.1)
    assert max(ys) - min(ys) == pytest.approx(bench.config.path.height_m, abs=0.1)
    assert min(xs) == pytest.approx(-r, abs=0.1)


def helical_range_m(bench) -> tuple[float, float]:
    """Where h leaves the band sliding at cos(theta) sin(delta) per metre, delta 1.5-4.5 deg
    (3 deg +- 0.5 deg initial, 1 deg heading noise)."""
    g = bench.grasp
    per_m = [math.cos(g.theta_rad) * math.sin(math.radians(d)) for d in (4.5, 1.5)]
    return (g.h0_m - g.h_min_m) / per_m[0], (g.h0_m - g.h_min_m) / per_m[1]


def test_steering_off_loses_the_object_at_the_helical_rate(steering_off):
    bench, _, _, _ = steering_off
    r = bench.result()
    assert not r["object_kept"] and r["lost_reason"] == "h left the secure band"
    low_m, high_m = helical_range_m(bench)
    assert low_m < r["lost_at_distance_m"] < high_m
    assert r["peak_abs_arm_deg"] < 0.5  # the arm was held straight


def test_steering_off_loses_it_for_other_seeds_too():
    for seed in (1, 2):
        bench = run_bench(False, seed)[0]
        low_m, high_m = helical_range_m(bench)
        assert low_m < bench.result()["lost_at_distance_m"] < high_m


def test_the_loop_runs_over_can(steering_on):
    bench, stats, frames, world = steering_on
    duration_s = world.kernel.now_s
    mocap = stats.per_id_frames[MOCAP_ID]
    assert mocap == pytest.approx(50 * duration_s, rel=0.01)
    steering = stats.per_id_frames[COMMAND_BASE + ARM_ID]
    assert steering == pytest.approx(20 * duration_s, rel=0.01)
    assert stats.per_id_frames[COMMAND_BASE + LEFT_ID] > 500  # speed commands and refreshes
    assert stats.per_id_frames[COMMAND_BASE + RIGHT_ID] > 500
    assert stats.mean_load(world.kernel.now_ns) < 0.2
    rejected = bench.result()["rejected_frames"]
    assert all(count == 0 for count in rejected.values())


def test_frames_decode_with_the_dbc(steering_on):
    bench, _, frames, _ = steering_on
    db = cantools.database.load_file(REPO_ROOT / "firmware" / "canbench.dbc")
    mocap = next(m for m in frames if m.arbitration_id == MOCAP_ID)
    decoded = db.decode_message(MOCAP_ID, bytes(mocap.data))
    assert decoded["H"] == pytest.approx(bench.grasp.h0_m, abs=0.003) and decoded["Tracked"] == 1
    state = [m for m in frames if m.arbitration_id == STEERING_STATE_ID][-1]
    decoded = db.decode_message(STEERING_STATE_ID, bytes(state.data))
    assert decoded["SteeringOn"] == 1 and abs(decoded["U"]) <= ARM_LIMIT_DEG


def test_the_scenario_runs_from_the_runner_and_plots(tmp_path):
    plot = tmp_path / "edge_roll.png"
    summary = run_scenario(
        RunOptions(
            "edge-roll",
            params={"steering": "off", "misalignment_deg": "10"},
            plot_path=plot,
            seed=0,
        )
    )
    result = summary["result"]
    assert result["object_kept"] is False and summary["sim_s"] < 600.0  # finished early
    assert summary["bus"]["bitrate_bps"] == 250_000
    assert set(summary["bus"]["latency_us"]) >= {"0x050", "0x103"}
    assert plot.stat().st_size > 10_000
    assert math.isfinite(result["peak_abs_h_error_mm"])
