"""Real-time factor of the full gripper bench, and where the time goes.

Everything runs at its stated rate: the plant at `plant_rate_hz` (its motor currents; pymunk at
`solver_period_s` of plant/config/gripper.toml, 500 Hz), each drive's fast loop,
estimator and communication poll at the rates in firmware/drive/config.toml, the supervisor's
SYNC/control cycle at `sync_hz`, heartbeats and host status; every frame crosses the timed
wire (arbitration, exact stuffed bit length, delivery through each controller's filters).

    python -m canbench.tools.benchmarks.gripper_rtf --seconds 4 --profile 20

prints the real-time factor (simulated seconds per wall second) for a grasp-and-hold run and,
with --profile N, the top N functions by cumulative time under cProfile (the profile itself
slows the run; its RTF is not the figure). cProfile sees only Python frames: profile a
pure-Python install (`CANBENCH_PURE=1 pip install .`) to see inside the core.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import can

from canbench.busdrivers.registry import use_world
from canbench.plant.world import World
from canbench.tools.benches.gripper import GripperScenario
from canbench.tools.build_info import core_build

REPO_ROOT = Path(__file__).resolve().parents[2]


def build(params: dict) -> tuple[World, GripperScenario]:
    world = World(seed=0)
    with use_world(world):
        scenario = GripperScenario(world, params)
    return world, scenario


def measure(seconds: float, params: dict) -> tuple[float, float, float, dict]:
    """Wall seconds for `seconds` of simulated time (after assembly), pymunk's step rate over
    them, and the result."""
    world, scenario = build(params)
    try:
        mechanics = scenario.plant.mechanics
        solver_steps = mechanics.solver_steps
        start = time.perf_counter()
        world.kernel.run_for(seconds)
        wall_s = time.perf_counter() - start
        solver_hz = (mechanics.solver_steps - solver_steps) / seconds
        return seconds, wall_s, solver_hz, scenario.result()
    finally:
        scenario.close()


def profile(seconds: float, params: dict, top: int) -> str:
    world, scenario = build(params)
    profiler = cProfile.Profile()
    try:
        profiler.enable()
        world.kernel.run_for(seconds)
        profiler.disable()
    finally:
        scenario.close()
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out).sort_stats("cumulative")
    stats.print_stats(top)
    # paths relative to the checkout and site-packages, so that two app.py stay apart
    text = out.getvalue().replace(str(REPO_ROOT) + "/", "")
    return text.replace(str(Path(can.__file__).parents[1]) + "/", "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated seconds")
    parser.add_argument("--object", default="sphere")
    parser.add_argument("--pose", default="outside")
    parser.add_argument("--plant-rate-hz", type=float, default=2000.0)
    parser.add_argument("--sync-hz", type=float, default=200.0)
    parser.add_argument("--profile", type=int, default=0, help="print the top N by cumulative")
    args = parser.parse_args(argv)
    if args.seconds <= 0:
        parser.error("--seconds must be > 0")
    params = {
        "object": args.object,
        "pose": args.pose,
        "plant_rate_hz": args.plant_rate_hz,
        "sync_hz": args.sync_hz,
    }
    sim_s, wall_s, solver_hz, result = measure(args.seconds, params)
    print(
        f"gripper bench: {sim_s:.1f} s simulated in {wall_s:.2f} s wall: "
        f"real-time factor {sim_s / wall_s:.2f}x "
        f"(plant {args.plant_rate_hz:.0f} Hz, pymunk {solver_hz:.0f} Hz, "
        f"SYNC {args.sync_hz:.0f} Hz; "
        f"grasped={result['grasped']}, phase={result['phase']}; core {core_build()})"
    )
    if args.profile:
        print(profile(args.seconds, params, args.profile))
    return 0


if __name__ == "__main__":
    sys.exit(main())
