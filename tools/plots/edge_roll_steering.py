"""Seed 000 fig. 12 on the bench: h - h0 against time with the steering on and off, and the path.

    python -m canbench.tools.plots.edge_roll_steering edge_roll.png [--seed 0]

Runs the edge-roll bench twice (steering on: 15.9 m; steering off: until the object leaves the
planner's band of h) and draws both runs in one figure, against time and distance rolled.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from canbench.plant.world import World
from canbench.tools.benches.edge_roll import EdgeRollScenario
from canbench.tools.benches.edge_roll_plot import plot_runs


def run(steering: bool, seed: int) -> EdgeRollScenario:
    world = World(seed)
    bench = EdgeRollScenario(world, {"steering": steering})
    world.kernel.run_until(bench.finished, 600.0)
    bench.close()
    return bench


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    benches = [run(True, args.seed), run(False, args.seed)]
    plot_runs(benches, args.path)
    for bench in benches:
        r = bench.result()
        print(
            f"steering {'on ' if r['steering'] else 'off'}: kept={r['object_kept']} "
            f"distance={r['distance_with_object_m']} m lost_at={r['lost_at_s']} s "
            f"peak |h-h0|={r['peak_abs_h_error_mm']} mm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
