"""Soak: a bench for many simulated minutes under faults, its memory sampled over the run.

    python -m canbench.tools.benchmarks.soak [--scenario gripper] [--minutes 10]
        [--corrupt 0.01] [--noise-sigma-v 0.01] [--cycle-period-s 1.0] [--sample-s 10]
        [--bound-mib 20] [--no-tracemalloc] [--json FILE]

Default: the gripper bench for 10 simulated minutes, grasp and release cycling, 1 % of frames
corrupted, the plant's sensor noise on plus extra noise on every sensor that takes it. Every
`--sample-s` simulated seconds it records the process RSS (/proc/self/statm) and, unless
`--no-tracemalloc`, the Python heap in use (tracemalloc current and peak). Growth is measured
from the first sample after a warm-up (10 % of the run) to the last one; the run fails (exit 1)
if either grew by more than `--bound-mib`, or if the bench raised. It prints a table and, with
`--json`, writes the figures. It is a script, not a test: ten minutes do not belong in CI.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from canbench.plant.world import World
from canbench.tools.faults import FaultInjector, FaultSpecError
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenarios import load_scenario

MIB = 1024 * 1024
WARM_UP_SHARE = 0.1  # growth is measured after the first 10 % of the run
DEFAULT_BOUND_MIB = 20.0  # stated bound: neither RSS nor the Python heap may grow more


@dataclass(frozen=True)
class Sample:
    sim_s: float
    wall_s: float
    rss_mib: float
    heap_mib: float | None
    heap_peak_mib: float | None


def rss_mib() -> float:
    """Resident set size of this process, from /proc (Linux)."""
    with open("/proc/self/statm") as statm:
        resident_pages = int(statm.read().split()[1])
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / MIB


def noisy_sensor_faults(scenario: str, params: dict[str, Any], sigma_v: float) -> list[str]:
    """`sensor:NAME:noisy` for each sensor of the scenario that takes noise (found by trying)."""
    if sigma_v <= 0:
        return []
    world = World()
    bench = load_scenario(scenario)(world, params)
    try:
        injector = FaultInjector.for_scenario(bench)
        specs = []
        for name in sorted(injector.targets["sensors"]):
            spec = f"sensor:{name}:noisy:sigma={sigma_v}"
            try:
                injector.inject(spec)
            except FaultSpecError:
                continue  # an encoder or current sensor has no "noisy" mode
            specs.append(spec)
        return specs
    finally:
        bench.close()


def soak(args: argparse.Namespace) -> dict[str, Any]:
    params: dict[str, Any] = dict(kv.split("=", 1) for kv in args.set)
    if args.cycle_period_s is not None:
        params["cycle_period_s"] = str(args.cycle_period_s)
    faults = [f"corrupt:can0:p={args.corrupt}"] if args.corrupt > 0 else []
    faults += noisy_sensor_faults(args.scenario, params, args.noise_sigma_v)
    faults += args.fault
    duration_s = args.minutes * 60.0
    samples: list[Sample] = []
    next_sample_s = [0.0]
    if args.tracemalloc:
        tracemalloc.start()
    wall_start = time.perf_counter()

    def sample(sim_s: float) -> None:
        heap = peak = None
        if args.tracemalloc:
            current, peak_bytes = tracemalloc.get_traced_memory()
            heap, peak = current / MIB, peak_bytes / MIB
        wall_s = time.perf_counter() - wall_start
        samples.append(Sample(round(sim_s, 3), round(wall_s, 2), rss_mib(), heap, peak))
        if args.verbose:
            print(f"  {sim_s:8.1f} s sim {wall_s:8.1f} s wall  rss {samples[-1].rss_mib:7.1f} MiB")

    def progress(sim_s: float, _duration_s: float, _wall_s: float) -> None:
        if sim_s >= next_sample_s[0]:
            sample(sim_s)
            next_sample_s[0] += args.sample_s

    options = RunOptions(
        args.scenario,
        duration_s,
        seed=args.seed,
        params=params,
        faults=tuple(faults),
        stop_when_finished=False,
    )
    error = None
    summary: dict[str, Any] = {}
    try:
        summary = run_scenario(options, progress)
    except Exception as exc:  # noqa: BLE001 - a soak reports a crash instead of dying
        error = f"{type(exc).__name__}: {exc}"
    sample(summary.get("sim_s", samples[-1].sim_s if samples else 0.0))
    if args.tracemalloc:
        tracemalloc.stop()
    return report(args, faults, samples, summary, error)


def report(args, faults, samples, summary, error) -> dict[str, Any]:
    warm = next((s for s in samples if s.sim_s >= WARM_UP_SHARE * args.minutes * 60), samples[0])
    last = samples[-1]
    rss_growth = last.rss_mib - warm.rss_mib
    heap_growth = None if last.heap_mib is None else last.heap_mib - warm.heap_mib
    within = rss_growth <= args.bound_mib and (heap_growth is None or heap_growth <= args.bound_mib)
    figures = {
        "scenario": args.scenario,
        "faults": faults,
        "sim_minutes": round(last.sim_s / 60.0, 3),
        "wall_s": last.wall_s,
        "error": error,
        "rss_mib": {
            "start": round(samples[0].rss_mib, 1),
            "after_warm_up": round(warm.rss_mib, 1),
            "end": round(last.rss_mib, 1),
            "peak": round(max(s.rss_mib for s in samples), 1),
            "growth": round(rss_growth, 2),
        },
        "heap_mib": None
        if last.heap_mib is None
        else {
            "start": round(samples[0].heap_mib, 2),
            "after_warm_up": round(warm.heap_mib, 2),
            "end": round(last.heap_mib, 2),
            "peak": round(max(s.heap_peak_mib for s in samples), 2),
            "growth": round(heap_growth, 3),
        },
        "bound_mib": args.bound_mib,
        "within_bound": within,
        "bus": summary.get("bus", {}),
        "result": summary.get("result", {}),
        "samples": [asdict(s) for s in samples],
    }
    return figures


def print_report(figures: dict[str, Any]) -> None:
    rss, heap = figures["rss_mib"], figures["heap_mib"]
    bus = figures["bus"]
    print(
        f"soak {figures['scenario']}: {figures['sim_minutes']} simulated min in "
        f"{figures['wall_s']} s wall; faults: {', '.join(figures['faults']) or 'none'}"
    )
    print(
        f"  RSS MiB   start {rss['start']}  after warm-up {rss['after_warm_up']}  "
        f"end {rss['end']}  peak {rss['peak']}  growth {rss['growth']}"
    )
    if heap is not None:
        print(
            f"  heap MiB  start {heap['start']}  after warm-up {heap['after_warm_up']}  "
            f"end {heap['end']}  peak {heap['peak']}  growth {heap['growth']}"
        )
    if bus:
        print(
            f"  bus       {bus.get('frames')} frames, {bus.get('error_frames')} error frames, "
            f"load {bus.get('bus_load')}"
        )
    result = figures["result"]
    for key in ("firm_grasps", "releases", "dropped", "rejected_frames"):
        if key in result:
            print(f"  {key:<9} {result[key]}")
    verdict = "within" if figures["within_bound"] else "OVER"
    print(f"  growth {verdict} the bound of {figures['bound_mib']} MiB; error: {figures['error']}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="gripper")
    parser.add_argument("--minutes", type=float, default=10.0, help="simulated minutes (10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--corrupt", type=float, default=0.01, help="share of frames corrupted")
    parser.add_argument("--noise-sigma-v", type=float, default=0.01, help="extra sensor noise")
    parser.add_argument("--cycle-period-s", type=float, default=1.0, help="grasp/release cycle")
    parser.add_argument("--sample-s", type=float, default=10.0, help="simulated s per sample")
    parser.add_argument("--bound-mib", type=float, default=DEFAULT_BOUND_MIB)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC")
    parser.add_argument("--tracemalloc", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--verbose", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    figures = soak(args)
    print_report(figures)
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0 if figures["within_bound"] and figures["error"] is None else 1


if __name__ == "__main__":
    sys.exit(main())
