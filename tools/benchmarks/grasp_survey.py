"""Grasp survey: the gripper bench over objects x poses x seeds, judged as the HIL tests judge.

The HIL tests run one seed per case; a model change (solver rate, iterations, a firmware gain)
should also hold over many seeds, since each seed draws other sensor noise. The survey is a
sweep (`canbench.tools.sweep`) of the gripper over object x pose and the seeds, on any of its
executors; it prints, per object and pose, how many seeds ended in a firm grasp that passes
every check of `grasp_failures`, with the range of times to the firm grasp. Seed ranges are
inclusive, as everywhere: `--seeds 10-59` is fifty seeds, 500 grasps.

    python -m canbench.tools.benchmarks.grasp_survey --seeds 10-59
    python -m canbench.tools.benchmarks.grasp_survey --seeds 0-9 --set plant_rate_hz=1000
    python -m canbench.tools.benchmarks.grasp_survey --seeds 10-109 --executor dask://HOST:8786

Exit status 1 if any case failed, 2 on bad options.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from canbench.tools.cli import key_value
from canbench.tools.scenario import ScenarioError, settings
from canbench.tools.sweep import Grid, Space, Sweep, run_sweep
from canbench.tools.sweep.command import SWEEP_ERRORS, make_executor
from canbench.tools.sweep.space import SpaceError, parse_seeds

OBJECTS = ("sphere", "poly12", "poly16", "cube", "cone", "bar")
POSES = ("inside", "outside")
#: inside, the first touch may turn no roller before the gripper halts: the paper's rule then
#: cannot classify, the grasp is UNDETERMINED (reported) and handled by the squeezing table
EXPECTED_TYPES = {"inside": ("squeezing", "undetermined"), "outside": ("acquisitive",)}
DURATION_S = 4.0
FIRM_WITHIN_S = 3.0
PEAK_SQUEEZE_NM = 1.4  # QT-0707B peak torque (paper)
UPPER_ROLLER_TOP_M = 0.065  # plant geometry: upper roller centres at 55 mm, radius 10 mm
CENTRED_MM = 2.0
DRAWN_IN_MM = 1.0
MIN_OPENING_MM = 5.0


def grasp_failures(result: dict[str, Any], pose: str) -> list[str]:
    """Why a gripper bench result is not a good grasp (empty: it is one).

    Firm within FIRM_WITHIN_S, never dropped, no false FIRM (the bench's judge: the plant
    agrees an object is held), of the type the pose calls for; the object drawn
    toward the centre, centred between the fingers, below the upper rollers' tops; held by both
    fingers short of the full stroke, never beyond the motor's peak torque; the figure-3 table
    iterated; no frame rejected by any node.
    """
    r = result
    why = []
    if r["phase"] != "FIRM":
        why.append(f"phase {r['phase']} ({r.get('reason')})")
    if not r["grasped"] or r["dropped"]:
        why.append(f"grasped={r['grasped']} dropped={r['dropped']}")
    if r["grasp_type"] not in EXPECTED_TYPES[pose]:
        why.append(f"grasp type {r['grasp_type']}")
    if r.get("false_firm"):
        why.append("false FIRM (the plant shows no object held)")
    if r["time_to_firm_grasp_s"] is None or r["time_to_firm_grasp_s"] >= FIRM_WITHIN_S:
        why.append(f"time to firm {r['time_to_firm_grasp_s']}")
    if not r["object_offset_mm"] < r["start_offset_mm"] - DRAWN_IN_MM:
        why.append(f"offset {r['start_offset_mm']} -> {r['object_offset_mm']} mm")
    x_mm, y_mm = r["object_pose_mm"]
    if not abs(x_mm) < CENTRED_MM:
        why.append(f"x {x_mm} mm")
    if not y_mm < UPPER_ROLLER_TOP_M * 1e3:
        why.append(f"y {y_mm} mm")
    for side in ("left", "right"):
        if not any(c.startswith(side) for c in r["contacts"]):
            why.append(f"no {side} contact")
    if not r["opening_width_mm"] > MIN_OPENING_MM:
        why.append(f"opening {r['opening_width_mm']} mm")
    if not r["peak_squeeze_torque_nm"] < PEAK_SQUEEZE_NM:
        why.append(f"peak squeeze {r['peak_squeeze_torque_nm']} N m")
    if not r["iterations"] > 0:
        why.append("decision table never iterated")
    if any(count for count in r["rejected_frames"].values()):
        why.append(f"rejected frames {r['rejected_frames']}")
    return why


def survey(objects: tuple[str, ...], poses: tuple[str, ...], seeds: tuple[int, ...],
           extra: dict[str, str]) -> Sweep:  # fmt: skip
    """The survey as a sweep: every object in every pose, with each seed."""
    space = Space(grids=(Grid("object", objects), Grid("pose", poses)))
    return Sweep("gripper", space, seeds=seeds, fixed=extra, duration_s=DURATION_S)


def row_result(row: dict[str, Any]) -> dict[str, Any]:
    """The bench's result dict back from a row's flat `result.*` columns."""
    result: dict[str, Any] = {}
    for key, value in row.items():
        if not key.startswith("result."):
            continue
        *path, leaf = key.split(".")[1:]
        target = result
        for part in path:
            target = target.setdefault(part, {})
        target[leaf] = value
    return result


def judge(row: dict[str, Any]) -> list[str]:
    """Why a survey row is not a good grasp (empty: it is one)."""
    if row["status"] != "ok":
        return [f"{row['status']}: {row['error']}"]
    return grasp_failures(row_result(row), row["param.pose"])


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return parse_seeds(text)
    except SpaceError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=_seeds, default=tuple(range(10)), help="0-9, 10-59, ...")
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--poses", default=",".join(POSES))
    parser.add_argument("--set", dest="params", type=key_value, action="append", default=[])
    parser.add_argument("--executor", default="local", help="local, serial, dask, dask://H:P")
    parser.add_argument("--workers", type=int, help="parallel trials (default: cores)")
    parser.add_argument("--out", type=Path, help="keep the sweep's rows (.jsonl/.csv/.parquet)")
    args = parser.parse_args(argv)
    try:
        extra = settings(args.params)
    except ScenarioError as exc:
        parser.error(str(exc))
    if {"object", "pose"} & extra.keys():
        parser.error("the survey sets object and pose itself: use --objects and --poses")
    objects, poses = tuple(args.objects.split(",")), tuple(args.poses.split(","))
    unknown = set(objects) - set(OBJECTS) | set(poses) - set(POSES)
    if unknown:
        parser.error(f"unknown object or pose: {', '.join(sorted(unknown))}")
    sweep = survey(objects, poses, args.seeds, extra)
    start = time.perf_counter()
    try:
        sweep.trials()  # a bad --set fails here, before any worker starts
        rows = _run(sweep, args.executor, args.workers, args.out)
    except (ScenarioError, *SWEEP_ERRORS) as exc:
        parser.error(str(exc))
    report(rows, objects, poses, len(args.seeds))
    passed = sum(not judge(row) for row in rows)
    wall_s = time.perf_counter() - start
    given = ", ".join(f"{key}={value}" for key, value in extra.items()) or "defaults"
    print(f"total {passed}/{len(rows)} ({given}; {wall_s:.0f} s wall)")
    return 0 if passed == len(rows) else 1


def _run(sweep: Sweep, executor_name: str, workers: int | None, out: Path | None) -> list[dict]:
    executor = make_executor(executor_name, workers)
    try:
        if out is not None:
            return run_sweep(sweep, executor, out).rows
        with tempfile.TemporaryDirectory(prefix="grasp-survey-") as folder:
            return run_sweep(sweep, executor, Path(folder, "survey.jsonl")).rows
    finally:
        executor.close()


def report(rows: list[dict[str, Any]], objects: tuple[str, ...], poses: tuple[str, ...],
           seeds: int) -> None:  # fmt: skip
    groups: dict[tuple[str, str], list[float]] = {(o, p): [] for o in objects for p in poses}
    for row in sorted(rows, key=lambda r: r["trial"]):
        obj, pose = row["param.object"], row["param.pose"]
        why = judge(row)
        if why:
            print(f"FAIL {obj} {pose} seed {row['seed']}: {'; '.join(why)}")
            continue
        groups[(obj, pose)].append(row["result.time_to_firm_grasp_s"])
    print(f"{'object':8} {'pose':8} {'firm':>7}  time to firm (s)")
    for (obj, pose), times in groups.items():
        span = f"{min(times):.2f}-{max(times):.2f}" if times else "-"
        print(f"{obj:8} {pose:8} {len(times):>3}/{seeds:<3}  {span}")


if __name__ == "__main__":
    sys.exit(main())
