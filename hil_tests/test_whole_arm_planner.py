"""The whole-arm grasp planner (seed 001 s.4.2, Algorithm 1) on the plant's layouts: the
preshape cages (gap inside the pair's cage interval), the path there is collision-free, the
squeeze closes the gap monotonically with the effectors' relative velocity along eta, an
unreachable cage is a reported failure, and `canbench plan whole-arm` prints, writes and
draws the plan."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from canbench.tools.cli import main
from canbench.tools.planning.planar_chain import tip_pose
from canbench.tools.planning.whole_arm_plan import (
    PlanningFailure,
    collides,
    gap_of,
    plan_grasp,
    split,
)
from canbench.tools.planning.whole_arm_problem import (
    build_problem,
    layout_params,
    object_polygon,
)


def plan_for(kind: str = "hexagon", pose=(0.0, 0.0, 0.0), seed: int = 0):
    rng = np.random.default_rng(seed)
    local = object_polygon(kind, layout_params("two_arms"), rng, 100)
    problem, settings = build_problem("two_arms", local, pose)
    return problem, settings, plan_grasp(problem, settings)


@pytest.fixture(scope="module")
def hexagon():
    return plan_for()


def test_the_computed_preshape_and_squeeze_match_the_hand_worked_bend(hexagon) -> None:
    """With the tip's heading along eta, the symmetric bend (a, -2a, a) puts the tip on the
    axis at x = -0.275 + 0.08 (1 + 2 cos a). The cage gap of 70 mm (mid 65-75 mm) puts the
    tips at -(35 + 17.5 + 4) mm: cos a = 0.8656, a = 30.0 deg, the hand-written preshape the
    planner replaces; its squeeze to 50 mm ends at 22 deg, the hand-written squeeze's."""
    problem, _, plan = hexagon
    first = split(problem, plan.preshape_rad)[0]
    assert first[1] == pytest.approx(-2 * first[0], abs=1e-4)
    assert first[2] == pytest.approx(first[0], abs=1e-4)
    tip_x = -0.275 + 0.08 * (1 + 2 * math.cos(first[0]))
    assert tip_x == pytest.approx(-(0.035 + 0.0175 + 0.004), abs=1e-6)
    assert plan.pair.cage.low_m < plan.preshape_gap_m < plan.pair.cage.high_m
    assert gap_of(problem, plan.preshape_rad) == pytest.approx(plan.preshape_gap_m, abs=1e-6)
    assert gap_of(problem, plan.squeeze_rad) == pytest.approx(plan.squeeze_gap_m, abs=1e-6)
    assert math.degrees(split(problem, plan.squeeze_rad)[0][0]) == pytest.approx(22.0, abs=0.3)


def test_the_path_to_the_cage_is_collision_free(hexagon) -> None:
    problem, settings, plan = hexagon
    for seg in plan.segments:
        if seg.phase != "preshape":
            continue
        for a, b in zip(seg.joints_rad[:-1], seg.joints_rad[1:], strict=True):
            for f in np.linspace(0.0, 1.0, 11):
                q = np.asarray(a) + f * (np.asarray(b) - np.asarray(a))
                assert not collides(problem, q, settings, with_object=True)


def test_the_squeeze_is_monotone_along_eta(hexagon) -> None:
    """Theorem 3: the gap decreases at every step, and the tips' relative velocity lies along
    eta (their difference stays parallel to the pair's axis) with fixed headings."""
    problem, _, plan = hexagon
    squeeze = plan.segments[-1].joints_rad
    gaps = [gap_of(problem, q) for q in squeeze]
    assert all(b < a for a, b in zip(gaps[:-1], gaps[1:], strict=True))
    ux, uy = plan.pair.axis
    headings = set()
    for q in squeeze:
        qs = split(problem, q)
        a = tip_pose(problem.arms[0], qs[0])
        b = tip_pose(problem.arms[-1], qs[-1])
        dx, dy = b[0] - a[0], b[1] - a[1]
        assert abs(dx * uy - dy * ux) < 1e-6  # the tips stay on eta
        headings.add((round(a[2], 6), round(b[2], 6)))
    assert len(headings) == 1


def test_thresholds_come_from_the_planned_squeeze(hexagon) -> None:
    """Held at contact 15 mm before c_s, the proximal joints' errors exceed
    torque_limit / kp = 1.2 / 15 = 4.6 deg: they saturate at the limit, and a threshold is half."""
    _, settings, plan = hexagon
    for arm in plan.predicted_torques_nm:
        assert max(abs(t) for t in arm) == pytest.approx(settings.torque_limit_nm)
    for arm, thresholds in zip(plan.predicted_torques_nm, plan.thresholds_nm, strict=True):
        assert thresholds == pytest.approx([0.5 * abs(t) for t in arm])


def test_an_unreachable_cage_is_a_planning_failure() -> None:
    """The triangle at 0 deg has no pair along the arms' axis; 90 deg puts one there. An object
    moved 0.2 m up is beyond the arms' reach."""
    with pytest.raises(PlanningFailure, match="no contact pair plans"):
        plan_for("triangle")
    _, _, plan = plan_for("triangle", (0.0, 0.0, math.radians(90.0)))
    assert plan.pair.separation_m == pytest.approx(0.05 * math.sqrt(3))
    with pytest.raises(PlanningFailure):
        plan_for("hexagon", (0.0, 0.2, 0.0))


def test_the_plan_command_prints_writes_and_draws(tmp_path, capsys) -> None:
    out_json, out_png = tmp_path / "plan.json", tmp_path / "plan.png"
    code = main(
        ["plan", "whole-arm", "--object", "square", "--json", str(out_json), "--plot", str(out_png)]
    )
    assert code == 0
    assert "arc-arc pair" in capsys.readouterr().out
    report = json.loads(out_json.read_text())
    assert report["feasible"] and report["contact_pair"]["immobile"]
    assert [s["phase"] for s in report["segments"]] == ["preshape", "preshape", "squeeze"]
    assert out_png.stat().st_size > 10_000
    assert main(["plan", "whole-arm", "--object", "triangle"]) == 1
    assert "planning failure" in capsys.readouterr().out
    assert main(["plan", "whole-arm", "--object", "circle"]) == 2
