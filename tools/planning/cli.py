"""`canbench plan KIND ...`: the host-side grasp planners, one sub-command per planner.

    canbench plan edge-roll [--mu-effector MU] [--mu-effector-b MU] [--mu-ground MU]
                            [--radius-m R] [--d-m D] [--aperture-rad PSI] [--samples N]
                            [--json FILE] [--plot FILE.png]
    canbench plan whole-arm [--layout L] [--object hexagon|square|triangle|random]
                            [--object-x-mm X] [--object-y-mm Y] [--object-angle-deg A]
                            [--seed N] [--json FILE] [--plot FILE.png]

Registered from tools/cli.py by `add_plan_command`; each planner has its `_add_<kind>`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from canbench.tools.planning.edge_roll_grasp import (
    EdgeRollProblem,
    Grasp,
    GraspProblemError,
    is_secure,
    phi_lower_bound_rad,
    rolling_direction,
)
from canbench.tools.planning.edge_roll_secure import Recommendation, recommend

H_GRID_M = np.round(np.arange(0.02, 0.2001, 0.02), 4)  # fig. 9's h span (0.05-0.18 m)
THETA_GRID_RAD = np.radians(np.arange(30.0, 85.1, 5.0))
SAMPLE_SEED = 0  # fig. 5 samples hθφ-space at random: a fixed seed keeps the plot reproducible


class PlanError(ValueError):
    """A planning input the planner cannot take: one line, exit 2."""


def add_plan_command(commands: Any) -> None:
    """Add `plan` and its planners to the top-level sub-parsers of `canbench`."""
    plan = commands.add_parser(
        "plan", help="grasp planners (seed 000 s.V: edge-roll; seed 001 s.4: whole-arm)"
    )
    kinds = plan.add_subparsers(dest="kind", metavar="KIND", required=True)
    _add_edge_roll(kinds)
    _add_whole_arm(kinds)


def _unit_interval_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _add_edge_roll(kinds: Any) -> None:
    p = kinds.add_parser("edge-roll", help="secure and rollable grasps (h, theta, phi)")
    p.add_argument("--mu-effector", type=_unit_interval_float, default=0.2, help="mu_A (0.2)")
    p.add_argument("--mu-effector-b", type=_unit_interval_float, help="mu_B (default: mu_A)")
    p.add_argument("--mu-ground", type=_unit_interval_float, default=0.7, help="mu_G (0.7)")
    p.add_argument("--radius-m", type=_unit_interval_float, default=0.0095)
    p.add_argument("--d-m", type=_unit_interval_float, default=0.14, help="contact spacing d")
    p.add_argument("--aperture-rad", type=_unit_interval_float, default=0.2, help="psi_A = psi_B")
    p.add_argument("--samples", type=int, default=600, help="random grasps for the plot (600)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the plan as JSON")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="fig. 5: the secure set")
    p.set_defaults(handler=cmd_plan_edge_roll)


def cmd_plan_edge_roll(args: argparse.Namespace, out: TextIO) -> int:
    try:
        problem = EdgeRollProblem(
            radius_m=args.radius_m,
            d_m=args.d_m,
            mu_a=args.mu_effector,
            mu_b=args.mu_effector if args.mu_effector_b is None else args.mu_effector_b,
            mu_ground=args.mu_ground,
            aperture_rad=args.aperture_rad,
        )
        plan = recommend(problem, H_GRID_M, THETA_GRID_RAD, (0.0, float(H_GRID_M[-1])))
        phi_lb_rad = plan.phi_lb_rad if plan is not None else phi_lower_bound_rad(problem)
    except GraspProblemError as exc:
        raise PlanError(str(exc)) from None
    report = plan_report(problem, plan, math.degrees(phi_lb_rad))
    out.write(_summary_line(report) + "\n")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.plot:
        from canbench.tools.planning.edge_roll_plot import plot_secure_set

        plot_secure_set(problem, plan, args.plot, args.samples, SAMPLE_SEED)
    return 0


def plan_report(
    problem: EdgeRollProblem, plan: Recommendation | None, phi_lb_deg: float
) -> dict[str, Any]:
    """The plan as JSON-ready data: the bounds, and the recommended grasp or why there is none."""
    report: dict[str, Any] = {
        "problem": {
            "radius_m": problem.radius_m,
            "d_m": problem.d_m,
            "mu_a": problem.mu_a,
            "mu_b": problem.mu_b,
            "mu_ground": problem.mu_ground,
            "aperture_rad": problem.aperture_rad,
        },
        "phi_lb_deg": round(phi_lb_deg, 2),
        "phi_lb_closed_form_deg": round(math.degrees(2 * math.atan(problem.mu_b)), 2),
        "phi_lb_contacts_swapped_deg": round(math.degrees(2 * math.atan(problem.mu_a)), 2),
        "feasible": plan is not None,
    }
    if plan is None:
        report["infeasible"] = (
            "no grasp on the grid is both secure and rollable: phi_ub(h, theta) <= phi_lb "
            "everywhere (the secure-set LP allows no |phi| as large as the rolling bound)"
        )
        return report
    g = plan.grasp
    report["phi_roll_max_deg"] = round(math.degrees(plan.phi_roll_max_rad), 2)
    report["recommended"] = {
        "h_m": round(g.h_m, 4),
        "theta_deg": round(math.degrees(g.theta_rad), 2),
        "phi_deg": round(math.degrees(g.phi_rad), 2),
        "phi_window_deg": [round(phi_lb_deg, 2), round(math.degrees(plan.phi_max_rad), 2)],
        "h_band_m": [round(plan.h_band_m[0], 4), round(plan.h_band_m[1], 4)],
        "secure": is_secure(problem, Grasp(g.h_m, g.theta_rad, g.phi_rad)),
        "rolls": rolling_direction(problem, g.phi_rad),
    }
    return report


def _summary_line(report: dict[str, Any]) -> str:
    line = f"phi_lb = {report['phi_lb_deg']} deg (2 atan mu_B = {report['phi_lb_closed_form_deg']})"
    if not report["feasible"]:
        return line + "; infeasible: " + report["infeasible"]
    r = report["recommended"]
    return (
        line + f"; recommended grasp h = {r['h_m']} m, theta = {r['theta_deg']} deg, "
        f"phi = {r['phi_deg']} deg; secure for h in {r['h_band_m']} m"
    )


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _add_whole_arm(kinds: Any) -> None:
    from canbench.tools.planning.convex_polygon import OBJECT_KINDS

    p = kinds.add_parser("whole-arm", help="restraint analysis, preshape (cage) and squeeze")
    p.add_argument("--layout", default="two_arms", help="a layout of plant/config/whole_arm.toml")
    p.add_argument("--object", choices=OBJECT_KINDS, default="hexagon")
    p.add_argument("--object-x-mm", type=_finite_float, help="default: the layout's placement")
    p.add_argument("--object-y-mm", type=_finite_float)
    p.add_argument("--object-angle-deg", type=_finite_float)
    p.add_argument("--seed", type=int, default=0, help="the random object's seed (0)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the plan as JSON")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="draw the plan")
    p.set_defaults(handler=cmd_plan_whole_arm)


def cmd_plan_whole_arm(args: argparse.Namespace, out: TextIO) -> int:
    """Plan; a planning failure is the answer (exit 1, one line), not an error."""
    from canbench.tools.output_paths import OutputPathError, check_outputs
    from canbench.tools.planning.whole_arm_plan import PlanningFailure
    from canbench.tools.planning.whole_arm_problem import default_pose, plan_document

    try:
        check_outputs({"json": args.json, "plot": args.plot})
    except OutputPathError as exc:
        raise PlanError(str(exc)) from None
    try:
        x_m, y_m, angle_rad = default_pose(args.layout)
    except PlanningFailure as exc:
        raise PlanError(str(exc)) from None
    if args.object_x_mm is not None:
        x_m = args.object_x_mm / 1000.0
    if args.object_y_mm is not None:
        y_m = args.object_y_mm / 1000.0
    if args.object_angle_deg is not None:
        angle_rad = math.radians(args.object_angle_deg)
    rng = np.random.default_rng(args.seed)
    pose = (x_m, y_m, angle_rad)
    try:
        report, problem, plan = plan_document(args.layout, args.object, pose, rng)
    except PlanningFailure as exc:
        out.write(f"planning failure: {exc}\n")
        _write_json(args.json, {"feasible": False, "failure": str(exc)})
        return 1
    pair = report["contact_pair"]
    out.write(
        f"{args.layout}, {args.object}: {pair['kind']} pair {pair['features']} "
        f"D = {pair['separation_m'] * 1000:.1f} mm, cage gap "
        f"{pair['cage_gap_m'][0] * 1000:.1f}-{pair['cage_gap_m'][1] * 1000:.1f} mm; preshape gap "
        f"{plan.preshape_gap_m * 1000:.1f} mm, squeeze to {plan.squeeze_gap_m * 1000:.1f} mm; "
        f"thresholds {[round(max(t), 3) for t in plan.thresholds_nm]} N m\n"
    )
    _write_json(args.json, report)
    if args.plot:
        from canbench.tools.output_files import atomic_output
        from canbench.tools.planning.whole_arm_plot import plot_plan

        with atomic_output(args.plot) as partial:
            plot_plan(problem, plan, partial, f"{args.layout}, {args.object}")
    return 0


def _write_json(path: Path | None, report: dict[str, Any]) -> None:
    from canbench.tools.output_files import atomic_output

    if path is not None:
        with atomic_output(path) as partial:
            partial.write_text(json.dumps(report, indent=1) + "\n")
