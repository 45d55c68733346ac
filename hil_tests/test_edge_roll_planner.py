"""The edge-roll grasp planner (seed 000, s.V): the phi bound, the secure-set LP against
hand-solved cases, the paper's trends, and the `canbench plan edge-roll` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from canbench.tools.cli import main
from canbench.tools.planning.edge_roll_grasp import (
    EdgeRollProblem,
    Grasp,
    GraspProblemError,
    is_secure,
    phi_lower_bound_rad,
    positive_span,
    rolling_direction,
    rolling_lp,
)
from canbench.tools.planning.edge_roll_secure import h_band_m, phi_upper_bound_rad

RADIUS_M = 0.0095  # seed 000 fig. 5
PAPER = EdgeRollProblem(RADIUS_M, 0.14, 0.2, 0.2, 0.7, 0.2)


def problem(**changes: float) -> EdgeRollProblem:
    fields = {
        "radius_m": RADIUS_M,
        "d_m": 0.14,
        "mu_a": 0.2,
        "mu_b": 0.2,
        "mu_ground": 0.7,
        "aperture_rad": 0.2,
    }
    return EdgeRollProblem(**{**fields, **changes})


# -- the LP itself, on matrices solved by hand --------------------------------------------------
def test_positive_span_of_hand_solved_sets() -> None:
    e1, e2 = np.eye(2)
    assert positive_span(np.column_stack([e1, e2, -e1 - e2])).feasible  # 1 + 1 + 1 = 0
    assert positive_span(np.column_stack([e1, -e1, e2, -e2])).feasible
    assert not positive_span(np.column_stack([e1, e2, -e1])).feasible  # nothing pulls along -e2
    rank_short = positive_span(np.column_stack([e1, -e1]))
    assert not rank_short.feasible and "rank" in rank_short.status


@pytest.mark.parametrize("h_m", [0.05, 0.13, 0.18])
@pytest.mark.parametrize("theta_deg", [45.0, 70.0, 85.0])
def test_a_frictionless_ground_contact_is_never_secure(h_m: float, theta_deg: float) -> None:
    """mu_G = 0: G gives one ray; with A's two and B's two that is 5 rays in R^5, and positive
    spanning R^n needs n + 1: no grasp is secure, whatever the aperture."""
    frictionless = problem(mu_ground=0.0, aperture_rad=1.745)
    for phi_deg in (0.0, 30.0, 60.0):
        assert not is_secure(frictionless, Grasp(h_m, math.radians(theta_deg), phi_deg))


@pytest.mark.parametrize("mu_ground", [0.5, 0.7, 1.0])
def test_secure_set_matches_the_hand_solved_single_station_case(mu_ground: float) -> None:
    """d = 0 (A, B at one station): A and B span every force across the axis and the axial
    torque on their own, so closure rests on G. Its moments about the station span the two
    cross-axis torques iff the force along G -> station lies inside G's cone:
    |90 deg - theta - atan(r / h)| < atan(mu_G), whatever phi."""
    single = problem(d_m=0.0, mu_ground=mu_ground)
    checked = 0
    for h_m in (0.03, 0.08, 0.13, 0.2):
        for theta_deg in range(20, 90, 4):
            off_axis_deg = abs(90.0 - theta_deg - math.degrees(math.atan(RADIUS_M / h_m)))
            cone_deg = math.degrees(math.atan(mu_ground))
            if abs(off_axis_deg - cone_deg) < 3.0:  # the pyramid is inscribed in the cone
                continue
            for phi_rad in (0.0, 0.6, -1.2):
                grasp = Grasp(h_m, math.radians(theta_deg), phi_rad)
                assert is_secure(single, grasp) == (off_axis_deg < cone_deg)
            checked += 1
    assert checked > 40


# -- rolling: the phi lower bound (s.V-B) -------------------------------------------------------
def test_phi_lower_bound_is_the_papers() -> None:
    phi_lb_deg = math.degrees(phi_lower_bound_rad(PAPER))
    assert phi_lb_deg == pytest.approx(22.62, abs=0.005)
    assert phi_lb_deg == pytest.approx(22.61, abs=0.02)  # as the paper prints it


@pytest.mark.parametrize("mu_b", [0.0, 0.1, 0.3, 0.5])
def test_phi_lower_bound_is_two_atan_mu_b_and_ignores_mu_a(mu_b: float) -> None:
    for mu_a in (0.0, 0.2, 0.6):
        found = phi_lower_bound_rad(problem(mu_a=mu_a, mu_b=mu_b))
        assert found == pytest.approx(2 * math.atan(mu_b), abs=1e-5)


def test_exactly_on_the_friction_cone_boundary_does_not_roll() -> None:
    """At phi = 2 atan(mu_B) the edge of B's friction cone passes through G: zero moment
    about G, and A's moment has the wrong sign, so the LP must be infeasible there and
    feasible just above."""
    boundary = 2 * math.atan(0.2)
    assert not rolling_lp(PAPER, boundary, clockwise=True).feasible
    assert not rolling_lp(PAPER, boundary - 1e-4, clockwise=True).feasible
    assert rolling_lp(PAPER, boundary + 1e-4, clockwise=True).feasible


def test_the_sign_of_phi_sets_the_rolling_direction() -> None:
    assert rolling_direction(PAPER, math.radians(45.0)) == "clockwise"
    assert rolling_direction(PAPER, math.radians(-45.0)) == "counter-clockwise"
    assert rolling_direction(PAPER, math.radians(10.0)) is None  # below the bound: no rolling


def test_a_sticky_effector_on_slippery_ground_cannot_roll() -> None:
    with pytest.raises(GraspProblemError):
        phi_lower_bound_rad(problem(mu_a=1.5, mu_b=1.5, mu_ground=0.2))


# -- the secure set's trends (s.V-A, fig. 5) ----------------------------------------------------
def test_phi_upper_bound_grows_with_h() -> None:
    theta = math.radians(70.0)
    bounds = [phi_upper_bound_rad(PAPER, h, theta) for h in (0.05, 0.13, 0.18)]
    assert all(b is not None for b in bounds)
    assert bounds[0] < bounds[1] < bounds[2]


def test_phi_upper_bound_grows_with_ground_friction() -> None:
    theta = math.radians(70.0)
    bounds = [phi_upper_bound_rad(problem(mu_ground=mu), 0.13, theta) for mu in (0.5, 0.7, 1.0)]
    assert all(b is not None for b in bounds)
    assert bounds[0] < bounds[1] < bounds[2]


def test_bisection_agrees_with_a_one_degree_scan() -> None:
    theta = math.radians(75.0)
    for h_m in (0.08, 0.16):
        scan = [k for k in range(91) if is_secure(PAPER, Grasp(h_m, theta, math.radians(k)))]
        assert scan == list(range(len(scan)))  # one interval from 0
        found = math.degrees(phi_upper_bound_rad(PAPER, h_m, theta))
        assert scan[-1] <= found < scan[-1] + 1


def test_h_band_edges_are_where_the_grasp_stops_being_secure() -> None:
    grasp = Grasp(0.15, math.radians(75.0), math.radians(5.0))
    low, high = h_band_m(PAPER, grasp, (0.0, 0.2))
    assert 0.0 < low < 0.15 and high == 0.2
    assert not is_secure(PAPER, Grasp(low - 1e-3, grasp.theta_rad, grasp.phi_rad))
    assert is_secure(PAPER, Grasp(low + 1e-3, grasp.theta_rad, grasp.phi_rad))


# -- the command --------------------------------------------------------------------------------
def test_plan_command_reports_the_bound_and_an_infeasible_lp(tmp_path, capsys) -> None:
    out = tmp_path / "p.json"
    assert main(["plan", "edge-roll", "--mu-effector", "0.2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["phi_lb_deg"] == pytest.approx(22.61, abs=0.02)
    # aperture 0.2 rad (fig. 5): no |phi| above 22.62 deg is secure in this LP
    assert report["feasible"] is False and "infeasible" in report
    assert "infeasible" in capsys.readouterr().out


def test_plan_command_recommends_a_feasible_grasp_and_plots(tmp_path) -> None:
    out, plot = tmp_path / "p.json", tmp_path / "p.png"
    argv = ["plan", "edge-roll", "--aperture-rad", "1.745", "--mu-effector-b", "0.3"]
    assert main([*argv, "--samples", "60", "--json", str(out), "--plot", str(plot)]) == 0
    report = json.loads(out.read_text())
    assert report["phi_lb_deg"] == pytest.approx(math.degrees(2 * math.atan(0.3)), abs=0.01)
    grasp = report["recommended"]
    assert grasp["secure"] and grasp["rolls"] == "clockwise"  # phi > 0
    assert report["phi_lb_deg"] < grasp["phi_deg"] <= grasp["phi_window_deg"][1]
    assert grasp["h_band_m"][0] <= grasp["h_m"] <= grasp["h_band_m"][1]
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv",
    [
        ["plan", "edge-roll", "--mu-ground", "-1"],
        ["plan", "edge-roll", "--aperture-rad", "4"],
        ["plan", "edge-roll", "--radius-m", "0"],
        ["plan"],
    ],
)
def test_bad_plan_input_is_one_line_and_exit_2(argv, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("canbench: error:") and len(err.splitlines()) == 1
