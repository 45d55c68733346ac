"""The gripper's grasp envelope: a sweep over start pose, mass and friction of all six objects.

    python -m canbench.tools.benchmarks.grasp_envelope run --samples 340 --out DIR [--workers N]
        [--groups round,cube,cone,bar]
    python -m canbench.tools.benchmarks.grasp_envelope report DIR [--plot envelope.png]

`run` is four sweeps (`canbench.tools.sweep`) of the gripper bench, one journal each in DIR:
the round objects (sphere, 12- and 16-face polyhedra), the cube, the cone and the bar, each
object at `--samples` random points of start x, y, angle, mass (log-uniform 0.01-1 kg) and
friction. The y range covers both grasp types: below the upper rollers' centres (55 mm) the
object starts mostly inside (squeezing), above them mostly outside (acquisitive), up to where
the rollers no longer reach it. Every trial holds a firm grasp `HOLD_S` so a late drop is seen.

`report` reads the journals and judges each trial by the bench's own judge (the plant's truth
beside the firmware's phase): firm (held, and the plant agrees), a reported failure with its
reason, a false FIRM (the firmware said FIRM while the plant showed no object held), and an
untrue NO_OBJECT (reported while the plant saw the object touched). It prints the table, the
draw-in comparison of the outside grasps and draws the picture.

Draw-in condition (a roller nip): an object pushed by a roller at a contact whose normal makes
the angle theta with the squeeze axis is drawn in only if the friction coefficient exceeds
tan(theta). For a first contact on an upper roller (centre height 55 mm, radius r) of an
object of radius R whose centre is dy above the rollers' centres, sin(theta) = dy / (R + r).
The polyhedra are taken as their circumscribed circle (the true normal is a face's, within
half a face angle of it); the cube, cone and bar are measured, not predicted.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from canbench.plant.gripper import ObjectSpec
from canbench.tools.benches.gripper import OBJECTS
from canbench.tools.sweep import Grid, LocalExecutor, Sample, Space, Sweep, run_sweep
from canbench.tools.sweep.journal import read_rows

HOLD_S = 1.0  # the Decisions: sweeps hold at least 1 s
DURATION_S = 5.5  # approach (< 1.7 s) + grasp timeout (4 s from the command) + settling
UPPER_ROLLER_Y_MM = 55.0  # plant/config/gripper.toml upper_roller_height_m
ROLLER_RADIUS_MM = 10.0
DRAW_IN_MARGIN = 1.2  # friction at least 20 % above tan(theta)
ROUND = ("sphere", "poly12", "poly16")
#: group -> (objects, y range mm, angle range deg)
GROUPS: dict[str, tuple[tuple[str, ...], tuple[float, float], tuple[float, float]]] = {
    "round": (ROUND, (35.0, 95.0), (0.0, 30.0)),
    "cube": (("cube",), (35.0, 95.0), (-45.0, 45.0)),
    "cone": (("cone",), (35.0, 95.0), (-60.0, 60.0)),
    "bar": (("bar",), (40.0, 110.0), (30.0, 150.0)),  # 90 deg: standing across the jaw
}


def envelope_sweeps(samples: int, sample_seed: int = 17) -> dict[str, Sweep]:
    """The four sweeps of the envelope, by group name."""
    sweeps = {}
    for name, (objects, (y_lo, y_hi), (a_lo, a_hi)) in GROUPS.items():
        space = Space(
            grids=(Grid("object", objects),),
            samples=(
                Sample("x_mm", "uniform", -15.0, 15.0),
                Sample("y_mm", "uniform", y_lo, y_hi),
                Sample("angle_deg", "uniform", a_lo, a_hi),
                Sample("mass_kg", "loguniform", 0.01, 1.0),
                Sample("friction", "uniform", 0.2, 1.2),
            ),
            sample_count=samples,
            sample_seed=sample_seed,
        )
        sweeps[name] = Sweep(
            "gripper", space, seeds=(0,), fixed={"hold_s": HOLD_S}, duration_s=DURATION_S
        )
    return sweeps


# -- judging the rows --------------------------------------------------------------------------
def outcome(row: dict[str, Any]) -> str:
    """One word for a trial: firm, FALSE FIRM, a reported failure's PHASE/REASON, or what else."""
    if row.get("status") != "ok":
        return f"trial {row.get('status')}"
    if row.get("result.false_firm"):
        return "FALSE FIRM"
    phase, reason = row.get("result.phase"), row.get("result.reason")
    if phase == "FIRM":
        return "firm" if row.get("result.grasped") else "firm, plant disagrees"
    if phase in ("FAILED", "LOST"):
        if reason == "NO_OBJECT" and row.get("result.plant_touched"):
            return "UNTRUE NO_OBJECT"
        return f"{phase}/{reason}"
    return f"no verdict ({phase})"


def draw_in_tan(obj: str, y_mm: float) -> float | None:
    """tan(theta) of the first contact on an upper roller; None when inside (dy <= 0) or out of
    the rollers' reach (dy >= R + r)."""
    spec = ObjectSpec(OBJECTS[obj].shape, size_m=OBJECTS[obj].size_m)
    reach_mm = spec.bounding_radius_m() * 1e3 + ROLLER_RADIUS_MM
    dy = y_mm - UPPER_ROLLER_Y_MM
    if dy <= 0.0 or dy >= reach_mm:
        return None
    return dy / math.sqrt(reach_mm**2 - dy**2)


def region(row: dict[str, Any]) -> str:
    return "inside" if row["param.y_mm"] < UPPER_ROLLER_Y_MM else "outside"


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per object and region, trials, firm share, each outcome's count."""
    cells: dict[tuple[str, str], Counter] = {}
    for row in rows:
        cells.setdefault((row["param.object"], region(row)), Counter())[outcome(row)] += 1
    lines = [
        "| object | start | trials | firm | false FIRM | untrue NO_OBJECT | reported failures |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for obj in OBJECTS:
        for where in ("inside", "outside"):
            counts = cells.get((obj, where))
            if not counts:
                continue
            n = sum(counts.values())
            others = ", ".join(
                f"{k} {v}"
                for k, v in counts.most_common()
                if k not in ("firm", "FALSE FIRM", "UNTRUE NO_OBJECT")
            )
            lines.append(
                f"| {obj} | {where} | {n} | {counts['firm']} ({100 * counts['firm'] / n:.0f} %) "
                f"| {counts['FALSE FIRM']} | {counts['UNTRUE NO_OBJECT']} | {others or '-'} |"
            )
    return "\n".join(lines)


def draw_in_comparison(rows: list[dict[str, Any]]) -> str:
    """Outside grasps of the round objects: firm share where the nip condition holds with the
    margin, where it fails, and what the failures said."""
    holds, fails = Counter(), Counter()
    for row in rows:
        obj = row["param.object"]
        if obj not in ROUND:
            continue
        tan_theta = draw_in_tan(obj, row["param.y_mm"])
        if tan_theta is None:
            continue
        mu = row["param.friction"]
        if mu >= DRAW_IN_MARGIN * tan_theta:
            holds[outcome(row)] += 1
        elif mu < tan_theta:
            fails[outcome(row)] += 1
    lines = []
    for name, counts in (("mu >= 1.2 tan(theta)", holds), ("mu < tan(theta)", fails)):
        n = sum(counts.values())
        share = f"{100 * counts['firm'] / n:.1f} %" if n else "-"
        detail = ", ".join(f"{k} {v}" for k, v in counts.most_common())
        lines.append(f"{name}: {n} trials, firm {counts['firm']} ({share}); {detail}")
    return "\n".join(lines)


COLOURS = {"firm": "C2", "FALSE FIRM": "k", "UNTRUE NO_OBJECT": "m"}
FAILURE_COLOURS = ("C0", "C1", "C3", "C4", "C5", "C6", "C7", "C8", "C9", "y")


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Per object: start y over start x (outcome colours), and for the round objects the
    outside trials' friction over tan(theta) with the draw-in line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({outcome(r) for r in rows} - set(COLOURS))
    colours = {**COLOURS, **dict(zip(kinds, FAILURE_COLOURS, strict=False))}
    fig, axes = plt.subplots(2, 6, figsize=(24, 9))
    for col, obj in enumerate(OBJECTS):
        ax = axes[0, col]
        mine = [r for r in rows if r["param.object"] == obj]
        for kind, colour in colours.items():
            pts = [r for r in mine if outcome(r) == kind]
            if pts:
                ax.scatter(
                    [r["param.x_mm"] for r in pts],
                    [r["param.y_mm"] for r in pts],
                    s=10,
                    c=colour,
                    label=f"{kind} ({len(pts)})",
                    marker="x" if kind in ("FALSE FIRM", "UNTRUE NO_OBJECT") else "o",
                )
        ax.axhline(UPPER_ROLLER_Y_MM, color="0.5", lw=0.8, ls="--")
        ax.set_title(f"{obj}: {len(mine)} trials", fontsize=10)
        ax.set_xlabel("start x [mm]")
        ax.set_ylabel("start y [mm] (upper rollers at 55)")
        ax.legend(fontsize=6, loc="upper right")
        ax = axes[1, col]
        outside = [(r, draw_in_tan(obj, r["param.y_mm"])) for r in mine]
        outside = [(r, t) for r, t in outside if t is not None]
        for kind, colour in colours.items():
            pts = [(r, t) for r, t in outside if outcome(r) == kind]
            if pts:
                ax.scatter(
                    [t for _, t in pts], [r["param.friction"] for r, _ in pts], s=10, c=colour
                )
        top = max((t for _, t in outside), default=1.0)
        ax.plot([0, top], [0, top], "k-", lw=1, label="mu = tan(theta)")
        ax.plot([0, top], [0, DRAW_IN_MARGIN * top], "k--", lw=1, label="mu = 1.2 tan(theta)")
        ax.set_xlim(0, min(top, 3.0))
        ax.set_ylim(0.15, 1.25)
        ax.set_xlabel("tan(theta) of the first upper-roller contact")
        ax.set_ylabel("friction")
        ax.set_title("outside starts" + ("" if obj in ROUND else " (circle approximation)"))
        ax.legend(fontsize=6, loc="lower right")
    fig.suptitle(
        f"grasp envelope: {len(rows)} trials, hold {HOLD_S} s; outcome by the bench's judge "
        "(plant truth beside the firmware's phase)",
        fontsize=13,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=80)
    plt.close(fig)


# -- command line ------------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    executor = LocalExecutor(args.workers)
    start = time.perf_counter()
    total = 0
    sweeps = envelope_sweeps(args.samples)
    for name in args.groups.split(","):
        sweep = sweeps[name]
        result = run_sweep(sweep, executor, args.out / f"{name}.jsonl", resume=args.resume)
        total += len(result.rows)
        print(f"{name}: {len(result.rows)} trials ({time.perf_counter() - start:.0f} s wall)")
    print(f"total {total} trials, {time.perf_counter() - start:.0f} s wall")
    return 0


def _report(args: argparse.Namespace) -> int:
    rows = [row for name in GROUPS for row in _rows(args.folder / f"{name}.jsonl")]
    if not rows:
        print(f"error: no envelope journals in {args.folder}", file=sys.stderr)
        return 2
    print(table(rows))
    print()
    print("draw-in condition, outside starts of sphere / poly12 / poly16:")
    print(draw_in_comparison(rows))
    wall = sum(r.get("wall_s") or 0.0 for r in rows)
    print(f"\n{len(rows)} trials, {wall:.0f} s of trial wall time summed over workers")
    if args.plot is not None:
        plot(rows, args.plot)
        print(f"picture: {args.plot}")
    return 0


def _rows(path: Path) -> list[dict[str, Any]]:
    return read_rows(path) if path.is_file() else []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run the envelope's sweeps")
    run.add_argument("--samples", type=int, default=340, help="random points per object")
    run.add_argument("--out", type=Path, required=True, help="folder for the journals")
    run.add_argument("--workers", type=int, default=None)
    run.add_argument("--resume", action="store_true")
    run.add_argument("--groups", default=",".join(GROUPS), help="of: " + ", ".join(GROUPS))
    report = commands.add_parser("report", help="table, draw-in comparison and picture")
    report.add_argument("folder", type=Path)
    report.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.command == "run" and args.samples < 1:
        parser.error("--samples must be >= 1")
    if args.command == "run" and set(args.groups.split(",")) - set(GROUPS):
        parser.error(f"--groups: choose from {', '.join(GROUPS)}")
    return _run(args) if args.command == "run" else _report(args)


if __name__ == "__main__":
    sys.exit(main())
