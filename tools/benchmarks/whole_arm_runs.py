"""Whole-arm runs: layout x object x seed over CAN, judged on the plant's truth.

Each case plans (the two-arm layout) or replays its waypoints (thirteen), runs the bench until
the host terminates, and prints the host's verdict beside the plant's: held (every effector on
the object, median object speed under 1 mm/s and under 0.5 mm of motion over the 0.5 s hold),
how far the object was pushed before the squeeze, and whether the host's measured-
monotonicity check passed. A planning failure is a row too.

    python -m canbench.tools.benchmarks.whole_arm_runs --seeds 0-4

Exit status 1 if a case that planned was not held, 2 on bad options.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from typing import Any

from canbench.plant.world import World
from canbench.tools.benches.whole_arm import WholeArmScenario
from canbench.tools.scenario import ScenarioError
from canbench.tools.sweep.space import SpaceError, parse_seeds

#: (label, bench parameters); the triangle turned 90 deg puts a vertex pair along the arms
CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("two_arms hexagon", {"object": "hexagon"}),
    ("two_arms square", {"object": "square"}),
    ("two_arms triangle@90", {"object": "triangle", "object_angle_deg": 90.0}),
    ("two_arms random", {"object": "random"}),
    ("thirteen hexagon 20 Hz", {"layout": "thirteen", "command_rate_hz": 20.0}),
    ("thirteen hexagon 250 Hz", {"layout": "thirteen", "command_rate_hz": 250.0}),
)
LIMIT_S = 10.0


def run_case(seed: int, options: dict[str, Any]) -> dict[str, Any]:
    world = World(seed)
    try:
        bench = WholeArmScenario(world, options)
    except ScenarioError as exc:
        return {"planned": False, "termination": str(exc)}
    speeds: list[float] = []
    xy: list[tuple[float, float]] = []

    def sample() -> None:
        if bench.planner.phase == "hold":
            speeds.append(bench.plant.state.object_speed_m_s)
            xy.append(bench.plant.state.object_pose[:2])

    world.kernel.every(0.01, sample, name="whole-arm-runs.hold")
    world.kernel.run_until(bench.finished, LIMIT_S)
    bench.close()
    r = bench.result()
    place = bench.config.placement
    pushed = max(
        (
            math.hypot(x - place.x_m, y - place.y_m)
            for _t, _d, (x, y), p in bench.trace
            if p in ("discover", "configure", "preshape")
        ),
        default=0.0,
    )
    held = (
        bool(speeds)
        and all(bench.plant.state.effector_contacts)
        and statistics.median(speeds) < 1e-3
        and math.dist(xy[0], xy[-1]) < 0.5e-3
    )
    measured = r["squeeze_measured"]
    return {
        "planned": r["planned"],
        "termination": r["termination"],
        "held": held,
        "pushed_mm": round(pushed * 1000, 1),
        "monotonic": None if measured is None else measured["monotonic"],
        "saturated": r["bus"]["saturated"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-4", help="inclusive range, e.g. 0-4")
    args = parser.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except SpaceError as exc:
        parser.error(str(exc))
    failed = 0
    started = time.perf_counter()
    print(f"{'case':26} seed  held  pushed  monotonic  saturated  termination")
    for label, options in CASES:
        for seed in seeds:
            row = run_case(seed, options)
            if "held" not in row:
                print(
                    f"{label:26} {seed:4}  -     -       -          -          {row['termination']}"
                )
                continue
            failed += row["planned"] and not row["held"]
            print(
                f"{label:26} {seed:4}  {'yes' if row['held'] else 'no ':4}  {row['pushed_mm']:5.1f}"
                f"   {str(row['monotonic']):9}  {str(row['saturated']):9}  {row['termination']}"
            )
    print(f"{len(CASES) * len(seeds)} runs in {time.perf_counter() - started:.0f} s wall")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
