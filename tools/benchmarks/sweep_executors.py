"""Sweep executors compared: the same gripper trials with `serial`, `local` and `dask`.

Each round runs the sweep once with each executor, in turn (so a change in the machine's load
hits all three alike); the figures are medians over the rounds. The trials are short gripper
grasps (`--duration` virtual seconds, 0.1 by default: assembly and the first contacts), at least
`--trials` (200): six objects x two poses x 17 seeds, 204 trials.

    python -m canbench.tools.benchmarks.sweep_executors [--trials 200] [--rounds 3]
        [--duration 0.1] [--workers 2] [--batch N] [--unbatched]

Reported: trials/s of each executor and its ratio to serial; the Dask executor's overhead per
trial, (T_dask - T_local) / N, as a share of the mean trial's wall time (of the local runs); and
the CPU time of this process per trial (the sweep's own work: the pool's parent, or the Dask
client with its in-process scheduler, which share the cores with the workers; the idle
LocalCluster's background is in every executor's figure), and first the CPU the idle cluster
takes per second (client and scheduler, workers, nannies). The Dask executor sends guided
batches (or `--batch N` trials a task); `--unbatched` adds a run of it with one trial a task
(`dask-1`, as before batching) to each round. The local pool and the LocalCluster
are each started once and kept for every round, as in use; the first round includes the pool's
start and both executors' first imports of the bench, which the median over the rounds leaves
out. The load average is printed before and after: on a shared machine it says how much the
figures mean.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from canbench.tools.benchmarks.grasp_survey import OBJECTS, POSES
from canbench.tools.build_info import core_build
from canbench.tools.sweep import Grid, LocalExecutor, SerialExecutor, Space, Sweep, run_sweep
from canbench.tools.sweep.executors import Executor

TRIALS_PER_SEED = len(OBJECTS) * len(POSES)
IDLE_S = 5.0  # how long the idle cluster's CPU is counted


def bench_sweep(trials: int, duration_s: float) -> Sweep:
    seeds = tuple(range(max(1, math.ceil(trials / TRIALS_PER_SEED))))
    space = Space(grids=(Grid("object", OBJECTS), Grid("pose", POSES)))
    return Sweep("gripper", space, seeds=seeds, duration_s=duration_s)


def timed(sweep: Sweep, executor: Executor, folder: Path, name: str) -> tuple[float, float, list]:
    """Wall and this process's CPU seconds of one sweep, and its rows."""
    start, cpu_start = time.perf_counter(), time.process_time()
    rows = run_sweep(sweep, executor, folder / f"{name}.jsonl").rows
    wall_s, cpu_s = time.perf_counter() - start, time.process_time() - cpu_start
    failed = [row for row in rows if row["status"] != "ok"]
    if failed:
        raise SystemExit(f"{name}: {len(failed)} trials failed, first: {failed[0]['error']}")
    return wall_s, cpu_s, rows


def idle_cpu_ms_per_s(dask: Any, seconds: float = IDLE_S) -> dict[str, float]:
    """CPU the idle cluster takes from the cores the trials share: this process (client and
    scheduler), the worker processes and their nannies, each in ms per second of wall time."""
    client = dask.client
    before = (
        time.process_time(),
        client.run(time.process_time),
        client.run(time.process_time, nanny=True),
    )
    start = time.perf_counter()
    time.sleep(seconds)
    after = (
        time.process_time(),
        client.run(time.process_time),
        client.run(time.process_time, nanny=True),
    )
    wall_s = time.perf_counter() - start
    workers = sum(after[1][k] - before[1][k] for k in before[1])
    nannies = sum(after[2][k] - before[2][k] for k in before[2])
    return {
        "client and scheduler": (after[0] - before[0]) / wall_s * 1e3,
        "workers": workers / wall_s * 1e3,
        "nannies": nannies / wall_s * 1e3,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=0.1, help="virtual s per trial")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch", type=int, help="trials per Dask task (default: guided)")
    parser.add_argument("--unbatched", action="store_true", help="also Dask, a trial a task")
    args = parser.parse_args(argv)
    from canbench.tools.sweep.dask_executor import DaskExecutor

    sweep = bench_sweep(args.trials, args.duration)
    n = len(sweep.trials())
    print(f"{n} gripper trials of {args.duration:g} s, {args.rounds} rounds, core {core_build()}")
    print(f"load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    start = time.perf_counter()
    dask = DaskExecutor(workers=args.workers)
    print(f"LocalCluster of {dask.workers} workers started in {time.perf_counter() - start:.1f} s")
    idle = idle_cpu_ms_per_s(dask)
    print(
        "idle LocalCluster, CPU ms per wall second: "
        + ", ".join(f"{k} {v:.0f}" for k, v in idle.items())
    )
    # name: the executor and, for Dask, its batch size for that run (None: guided)
    executors: dict[str, tuple[Executor, int | None]] = {
        "serial": (SerialExecutor(), None),
        "local": (LocalExecutor(args.workers), None),
        "dask": (dask, args.batch),
    }
    if args.unbatched:
        executors["dask-1"] = (dask, 1)
    times: dict[str, list[float]] = {name: [] for name in executors}
    cpu: dict[str, list[float]] = {name: [] for name in executors}
    trial_walls: list[float] = []
    try:
        with tempfile.TemporaryDirectory(prefix="sweep-bench-") as scratch:
            for round_ in range(args.rounds):
                for name, (executor, batch) in executors.items():
                    folder = Path(scratch, f"{round_}")
                    folder.mkdir(exist_ok=True)
                    if executor is dask:
                        dask.batch = batch
                    wall_s, cpu_s, rows = timed(sweep, executor, folder, name)
                    times[name].append(wall_s)
                    cpu[name].append(cpu_s)
                    if name == "local":
                        trial_walls += [row["wall_s"] for row in rows]
                    print(
                        f"round {round_ + 1} {name:6} {wall_s:7.1f} s  {n / wall_s:6.2f} trials/s"
                    )
    finally:
        for executor, _ in executors.values():
            executor.close()
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    report(times, cpu, n, statistics.mean(trial_walls))
    return 0


def report(
    times: dict[str, list[float]], cpu: dict[str, list[float]], n: int, mean_trial_s: float
) -> None:
    median = {name: statistics.median(values) for name, values in times.items()}
    print(f"{'executor':8} {'median s':>9} {'trials/s':>9} {'vs serial':>9} {'own CPU/trial':>14}")
    for name, wall_s in median.items():
        own_ms = statistics.median(cpu[name]) / n * 1e3
        print(
            f"{name:8} {wall_s:9.1f} {n / wall_s:9.2f} {median['serial'] / wall_s:8.2f}x"
            f" {own_ms:11.1f} ms"
        )
    for name in (name for name in median if name.startswith("dask")):
        overhead_s = (median[name] - median["local"]) / n
        print(
            f"{name} overhead per trial (T_{name} - T_local) / N = {overhead_s * 1e3:.1f} ms, "
            f"{overhead_s / mean_trial_s:.1%} of the mean trial's {mean_trial_s:.3f} s wall"
        )


if __name__ == "__main__":
    sys.exit(main())
