"""Grasp survey: the gripper bench over objects x poses x seeds, judged as the HIL tests judge.

The HIL tests run one seed per case; a model change (solver rate, iterations, a firmware gain)
should also hold over many seeds, since each seed draws other sensor noise. This runs every
case on a process pool and prints, per object and pose, how many seeds ended in a firm grasp
that passes every check of `grasp_failures`, with the range of times to the firm grasp.

    python -m canbench.tools.benchmarks.grasp_survey --seeds 10-60
    python -m canbench.tools.benchmarks.grasp_survey --seeds 0-10 --set plant_rate_hz=1000

Exit status 1 if any case failed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from canbench.tools.cli import key_value
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenario import ScenarioError

OBJECTS = ("sphere", "poly12", "poly16", "cube", "bar")
POSES = ("inside", "outside")
EXPECTED_TYPE = {"inside": "squeezing", "outside": "acquisitive"}
DURATION_S = 4.0
FIRM_WITHIN_S = 3.0
PEAK_SQUEEZE_NM = 1.4  # QT-0707B peak torque (paper)
UPPER_ROLLER_TOP_M = 0.065  # plant geometry: upper roller centres at 55 mm, radius 10 mm
CENTRED_MM = 2.0
DRAWN_IN_MM = 1.0
MIN_OPENING_MM = 5.0


def grasp_failures(result: dict[str, Any], pose: str) -> list[str]:
    """Why a gripper bench result is not a good grasp (empty: it is one).

    Firm within FIRM_WITHIN_S, never dropped, of the type the pose calls for; the object drawn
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
    if r["grasp_type"] != EXPECTED_TYPE[pose]:
        why.append(f"grasp type {r['grasp_type']}")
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


def run_case(case: tuple[str, str, int, dict[str, str]]) -> tuple[list[str], float | None]:
    obj, pose, seed, extra = case
    summary = run_scenario(
        RunOptions(
            "gripper",
            duration_s=DURATION_S,
            seed=seed,
            params={**extra, "object": obj, "pose": pose},
        )
    )
    result = summary["result"]
    return grasp_failures(result, pose), result["time_to_firm_grasp_s"]


def _seeds(text: str) -> range:
    start, sep, stop = text.partition("-")
    try:
        return range(int(start), int(stop)) if sep else range(int(start))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or FIRST-END, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=_seeds, default=range(10), help="N or FIRST-END")
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--poses", default=",".join(POSES))
    parser.add_argument("--set", dest="params", type=key_value, action="append", default=[])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    extra = dict(args.params)
    if {"object", "pose"} & extra.keys():
        parser.error("the survey sets object and pose itself: use --objects and --poses")
    groups = [(o, p) for o in args.objects.split(",") for p in args.poses.split(",")]
    unknown = {o for o, _ in groups} - set(OBJECTS) | {p for _, p in groups} - set(POSES)
    if unknown:
        parser.error(f"unknown object or pose: {', '.join(sorted(unknown))}")
    cases = [(o, p, seed, extra) for o, p in groups for seed in args.seeds]
    start = time.perf_counter()
    try:
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            outcomes = list(pool.map(run_case, cases))
    except ScenarioError as exc:  # a bad --set: the first case says so for all of them
        parser.error(str(exc))
    passed = 0
    rows: dict[tuple[str, str], list[float]] = {group: [] for group in groups}
    for (obj, pose, seed, _), (why, firm_s) in zip(cases, outcomes, strict=True):
        if why:
            print(f"FAIL {obj} {pose} seed {seed}: {'; '.join(why)}")
            continue
        passed += 1
        rows[(obj, pose)].append(firm_s)
    print(f"{'object':8} {'pose':8} {'firm':>7}  time to firm (s)")
    for (obj, pose), times in rows.items():
        span = f"{min(times):.2f}-{max(times):.2f}" if times else "-"
        print(f"{obj:8} {pose:8} {len(times):>3}/{len(args.seeds):<3}  {span}")
    wall_s = time.perf_counter() - start
    settings = ", ".join(f"{key}={value}" for key, value in extra.items()) or "defaults"
    print(f"total {passed}/{len(cases)} ({settings}; {wall_s:.0f} s wall)")
    return 0 if passed == len(cases) else 1


if __name__ == "__main__":
    sys.exit(main())
