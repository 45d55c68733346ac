"""Gain-latency map of edge-rolling: distance kept over Ki and motion-capture latency.

Each cell drives the 2.4 m x 1.55 m square with steering on, up to the paper's 15.9 m, and
records how far the object came with it; a cell's figure is the median over the seeds, and
the plot marks cells in which every seed kept the object for 15.9 m. The paper gives neither
Ki nor its capture rate or latency (s.VI-B), so the map is where it could have been.

Two models (`--model`):
- `loop` (default): the plant (canbench.plant.ckbot.edge_roll) and the M3 servo module plant
  stepped at the bench's 5 ms, closed by the loop the bench runs over CAN, replayed in
  Python: mocap samples at `mocap_rate_hz` delivered `latency` later, the controller's 20 Hz
  integral with its clamp and stale-sample hold, the module's 100 Hz position law
  duty = kp / stall torque * (u - angle). No wire, so no frame timing: a few seconds a run.
- `bench`: the full CAN bench, every node on the wire (about 50-190 s of wall a run here).

    python -m canbench.tools.benchmarks.edge_roll_map --ki 1,2,5,10,20 --latency 0.02,0.1,0.3 \\
        --seeds 0-2 --json map.json --plot map.png [--set reach_forward_m=-0.05] [--jobs 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from canbench.firmware.ckbot.config import EdgeSteeringParams, load_firmware_params
from canbench.plant.ckbot.edge_roll import EdgeRollPlant, load_edge_roll_params
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.world import World
from canbench.tools.benches.edge_roll import EdgeRollScenario
from canbench.tools.benches.edge_roll_hosts import legs_for_distance
from canbench.tools.planning.edge_roll_bench_grasp import planned_grasp

PAPER_DISTANCE_M = 15.9
TIMEOUT_S = 700.0
LOOP_DT_S = 0.005  # the bench's PLANT_STEP_S
CONTROLLER_EVERY = 10  # 50 ms: the controller's loop_period_s
MODULE_EVERY = 2  # 10 ms: the module firmware's loop
MOCAP_RATE_HZ = 50.0  # the bench's default


def run_cell(
    model: str, ki: float, latency_s: float, seed: int, extra: dict[str, float]
) -> dict[str, Any]:
    run = run_loop if model == "loop" else run_bench
    kept_m, held, peak_m = run(ki, latency_s, seed, dict(extra))
    return {
        "ki": ki,
        "latency_s": latency_s,
        "seed": seed,
        "distance_kept_m": round(kept_m, 3),
        "kept": held,
        "peak_abs_h_error_mm": round(peak_m * 1000.0, 2),
    }


def run_bench(
    ki: float, latency_s: float, seed: int, extra: dict[str, float]
) -> tuple[float, bool, float]:
    world = World(seed)
    bench = EdgeRollScenario(
        world,
        {"ki": ki, "mocap_latency_s": latency_s, "distance_m": PAPER_DISTANCE_M, **extra},
    )
    world.kernel.run_until(bench.finished, TIMEOUT_S)
    bench.close()
    r = bench.result()
    return r["distance_with_object_m"], r["object_kept"], bench.peak_error_m


def run_loop(
    ki: float, latency_s: float, seed: int, extra: dict[str, float]
) -> tuple[float, bool, float]:
    """The plant and M3 closed by the bench's loop in Python (module docstring)."""
    rate_hz = extra.pop("mocap_rate_hz", MOCAP_RATE_HZ)
    speed_m_s = extra.pop("speed_m_s", 0.03)
    bench_defaults = EdgeRollScenario.resolve({})  # the same start as the bench's
    params = load_edge_roll_params()
    rad = math.radians(extra.pop("misalignment_deg", bench_defaults["misalignment_deg"]))
    disturbance = dataclasses.replace(params.disturbance, initial_misalignment_rad=rad)
    reach_m = extra.pop("reach_forward_m", bench_defaults["reach_forward_m"])
    base = dataclasses.replace(params.base, reach_forward_m=reach_m)
    params = dataclasses.replace(params, disturbance=disturbance, base=base)
    grasp = planned_grasp(params)
    world = World(seed)  # the same named random streams as the bench
    plant = EdgeRollPlant(params, grasp, world.kernel.rng("edge-roll"))
    arm = ServoModule(load_servo_params(), world.kernel.rng("module3"))
    steering = load_firmware_params().edge_steering
    servo = load_firmware_params().servo
    loop = _Loop(ki, grasp.h0_m, math.radians(steering.arm_limit_deg), steering)
    duty_per_rad = servo.kp_nm_per_rad / servo.stall_torque_nm
    legs = legs_for_distance(params, PAPER_DISTANCE_M)
    deliveries: list[tuple[int, float]] = []
    pot = load_servo_params().potentiometer
    step = 0
    peak_m = 0.0
    for leg in legs:
        left, right = leg.wheel_speeds(params.base, speed_m_s)
        for _ in range(round(leg.length_m / speed_m_s / LOOP_DT_S)):
            t = step * LOOP_DT_S
            if step % round(1.0 / rate_hz / LOOP_DT_S) == 0:
                deliveries.append((step + round(latency_s / LOOP_DT_S), plant.measured_h_m()))
            while deliveries and deliveries[0][0] <= step:
                loop.sample(deliveries.pop(0)[1], t)
            if step % CONTROLLER_EVERY == 0:
                loop.step(t)
            if step % MODULE_EVERY == 0:
                angle = pot.angle_rad(arm.pot_voltage_v())
                arm.set_drive(max(-1.0, min(1.0, duty_per_rad * (loop.u_rad - angle))))
            arm.step(LOOP_DT_S)
            state = plant.step(LOOP_DT_S, left, right, arm.state.angle_rad)
            step += 1
            if not state.object_held:
                return state.lost_at_distance_m or 0.0, False, peak_m
            peak_m = max(peak_m, abs(state.h_m - grasp.h0_m))
    return plant.state.distance_m, True, peak_m


class _Loop:
    """The controller's step as firmware/ckbot/edge_steering.py runs it, without the frames."""

    def __init__(self, ki: float, h0_m: float, limit_rad: float, p: EdgeSteeringParams) -> None:
        self.ki, self.h0_m, self.limit_rad, self.p = ki, h0_m, limit_rad, p
        self.integral_m_s = 0.0
        self.u_rad = 0.0
        self.h_m: float | None = None
        self.at_s = -math.inf

    def sample(self, h_m: float, now_s: float) -> None:
        self.h_m, self.at_s = h_m, now_s

    def step(self, now_s: float) -> None:
        if self.h_m is None or now_s - self.at_s > self.p.stale_after_s:
            return
        bound = self.limit_rad / self.ki
        integral = self.integral_m_s + (self.h_m - self.h0_m) * self.p.loop_period_s
        self.integral_m_s = max(-bound, min(bound, integral))
        self.u_rad = max(-self.limit_rad, min(self.limit_rad, self.ki * self.integral_m_s))


def _floats(text: str) -> list[float]:
    return [float(part) for part in text.split(",") if part]


def _seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def _extra(pairs: list[str]) -> dict[str, float]:
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in ("reach_forward_m", "mocap_rate_hz", "misalignment_deg", "speed_m_s"):
            raise SystemExit(f"edge_roll_map: error: --set takes no {key!r}")
        out[key] = float(value)
    return out


def plot_map(cells: list[dict[str, Any]], path: Path, title: str) -> None:
    """Colour: the largest |h - h0| over the seeds; text: that and the median distance kept."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kis = sorted({c["ki"] for c in cells})
    lats = sorted({c["latency_s"] for c in cells})
    peaks = [[_peak_mm(cells, ki, lat) for ki in kis] for lat in lats]
    fig, ax = plt.subplots(figsize=(1.3 * len(kis) + 2.5, 0.9 * len(lats) + 2), layout="tight")
    image = ax.imshow(peaks, origin="lower", cmap="magma_r", vmin=0.0)
    top = max(max(row) for row in peaks)
    for i, lat in enumerate(lats):
        for j, ki in enumerate(kis):
            mine = [c for c in cells if c["ki"] == ki and c["latency_s"] == lat]
            kept = all(c["kept"] for c in mine)
            label = f"{peaks[i][j]:.0f} mm\n" + ("kept" if kept else f"{_median(mine):.1f} m")
            color = "w" if peaks[i][j] > 0.5 * top else "k"
            ax.text(j, i, label, ha="center", va="center", color=color, fontsize=8)
    ax.set_xticks(range(len(kis)), [f"{k:g}" for k in kis])
    ax.set_yticks(range(len(lats)), [f"{1000 * lat:g}" for lat in lats])
    ax.set_xlabel("Ki [rad/(m s)]")
    ax.set_ylabel("motion-capture latency [ms]")
    ax.set_title(
        title + "\npeak |h - h0| over the seeds; kept: every seed 15.9 m, else median distance",
        fontsize=9,
    )
    fig.colorbar(image, ax=ax, label="peak |h - h0| [mm]")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _peak_mm(cells: list[dict[str, Any]], ki: float, latency_s: float) -> float:
    return max(
        c["peak_abs_h_error_mm"] for c in cells if c["ki"] == ki and c["latency_s"] == latency_s
    )


def _median(cells: list[dict[str, Any]]) -> float:
    return statistics.median(c["distance_kept_m"] for c in cells)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ki", type=_floats, default=[1.0, 2.0, 5.0, 10.0, 20.0])
    parser.add_argument("--latency", type=_floats, default=[0.02, 0.1, 0.3])
    parser.add_argument("--seeds", type=_seeds, default=[0, 1])
    parser.add_argument("--set", dest="extra", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--model", choices=("loop", "bench"), default="loop")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plot", type=Path)
    args = parser.parse_args(argv)
    extra = _extra(args.extra)
    jobs = [
        (args.model, ki, lat, seed, extra)
        for ki in args.ki
        for lat in args.latency
        for seed in args.seeds
    ]
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        cells = list(pool.map(run_cell, *zip(*jobs, strict=True)))
    wall_s = time.monotonic() - started
    for c in cells:
        print(
            f"Ki={c['ki']:g} latency={1000 * c['latency_s']:g} ms seed={c['seed']}: "
            f"kept {c['distance_kept_m']:.2f} m, peak |h - h0| {c['peak_abs_h_error_mm']:.1f} mm"
        )
    print(f"{len(cells)} runs in {wall_s:.0f} s wall")
    if args.json:
        report = {"model": args.model, "set": extra, "wall_s": round(wall_s), "cells": cells}
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    if args.plot:
        title = f"edge-roll ({args.model} model), steering on"
        title += "".join(f", {k}={v:g}" for k, v in extra.items())
        plot_map(cells, args.plot, title)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
