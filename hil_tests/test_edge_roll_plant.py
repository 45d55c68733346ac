"""The edge-rolling plant (seed 000, s.V-VI-B): the helical slide of the paper's kinematics with
no pull toward h0, the arm's geometry, and the grasp sets from the planner."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from canbench.plant.ckbot.edge_roll import (
    LOST_BAND,
    LOST_INSECURE,
    LOST_NO_ROLL,
    EdgeRollParams,
    EdgeRollPlant,
    RollingGrasp,
    load_edge_roll_params,
    rectangle_corners,
    rectangle_legs,
)
from canbench.tools.planning.edge_roll_bench_grasp import planned_grasp

PARAMS = load_edge_roll_params()
SPEED_M_S = 0.03  # 0.3 m in 10 s (fig. 12b)
KI_RAD_PER_M_S = 5.0
PAPER_DISTANCE_M = 15.9


@pytest.fixture(scope="module")
def grasp() -> RollingGrasp:
    return planned_grasp(PARAMS)


def quiet(misalignment_rad: float, params: EdgeRollParams = PARAMS) -> EdgeRollParams:
    """A fixed misalignment and no heading noise: the slide's rate is then exact."""
    disturbance = dataclasses.replace(
        params.disturbance,
        initial_misalignment_rad=misalignment_rad,
        initial_misalignment_std_rad=0.0,
        heading_noise_std_rad=0.0,
    )
    return dataclasses.replace(params, disturbance=disturbance)


def with_reach(forward_m: float, params: EdgeRollParams) -> EdgeRollParams:
    return dataclasses.replace(
        params, base=dataclasses.replace(params.base, reach_forward_m=forward_m)
    )


def straight(
    plant: EdgeRollPlant, seconds: float, dt_s: float = 0.01, speed_m_s: float = SPEED_M_S
):
    left, right = plant.params.base.wheel_speeds(speed_m_s, 0.0)
    state = plant.state
    for _ in range(round(seconds / dt_s)):
        state = plant.step(dt_s, left, right, state.arm_angle_rad)
    return state


def test_no_pull_toward_h0_the_slide_is_linear_in_time(grasp: RollingGrasp) -> None:
    """Constant gamma: h drifts at cos(theta) v sin(gamma) for as long as it lasts, no decay."""
    plant = EdgeRollPlant(quiet(math.radians(3.0)), grasp, np.random.default_rng(0))
    after_10 = straight(plant, 10.0).h_m - grasp.h0_m
    after_20 = straight(plant, 10.0).h_m - grasp.h0_m
    rate = -math.cos(grasp.theta_rad) * SPEED_M_S * math.sin(math.radians(3.0))
    assert after_10 == pytest.approx(10.0 * rate, rel=1e-9)
    assert after_20 == pytest.approx(2.0 * after_10, rel=1e-9)


@pytest.mark.parametrize(("sign", "h_moves"), [(1.0, -1.0), (-1.0, 1.0)])
def test_positive_gamma_slides_the_object_up_so_h_falls(
    grasp: RollingGrasp, sign: float, h_moves: float
) -> None:
    plant = EdgeRollPlant(quiet(sign * math.radians(3.0)), grasp, np.random.default_rng(0))
    state = straight(plant, 1.0)
    assert state.gamma_rad == pytest.approx(sign * math.radians(3.0))
    assert (state.h_m - grasp.h0_m) * h_moves > 0.0


@pytest.mark.parametrize("forward_m", [0.0, 0.1, -0.1])
def test_turning_the_arm_moves_h_by_the_reach_geometry(
    grasp: RollingGrasp, forward_m: float
) -> None:
    """dh = cos(theta) (x_e cos(delta) + y_e sin(delta)) d(alpha), the base standing still."""
    delta = math.radians(2.0)
    params = with_reach(forward_m, quiet(delta))
    plant = EdgeRollPlant(params, grasp, np.random.default_rng(2))
    state0 = plant.step(0.01, 0.0, 0.0, 0.0)
    state1 = plant.step(0.01, 0.0, 0.0, math.radians(5.0))
    assert state1.gamma_rad - state0.gamma_rad == pytest.approx(math.radians(5.0))
    reach_m = forward_m * math.cos(delta) + params.base.reach_left_m * math.sin(delta)
    expected_m = math.cos(grasp.theta_rad) * reach_m * math.radians(5.0)
    assert state1.h_m - state0.h_m == pytest.approx(expected_m, rel=1e-9, abs=1e-15)


def test_a_reach_across_the_base_takes_corners_without_sliding(grasp: RollingGrasp) -> None:
    """x_e = 0: E lies on the axle line and moves along the heading in a turn."""
    plant = EdgeRollPlant(quiet(0.0), grasp, np.random.default_rng(0))
    arc = rectangle_legs(PARAMS.path, 1)[1]
    left, right = arc.wheel_speeds(PARAMS.base, SPEED_M_S)
    for _ in range(round(arc.length_m / SPEED_M_S / 0.01)):
        state = plant.step(0.01, left, right, 0.0)
    assert state.h_m == pytest.approx(grasp.h0_m, abs=1e-12)
    ahead = EdgeRollPlant(with_reach(0.05, quiet(0.0)), grasp, np.random.default_rng(0))
    for _ in range(100):
        state = ahead.step(0.01, left, right, 0.0)
    yaw_rate = SPEED_M_S / PARAMS.path.turn_radius_m
    assert state.h_m - grasp.h0_m == pytest.approx(
        math.cos(grasp.theta_rad) * yaw_rate * 0.05 * 1.0, rel=1e-6
    )


def test_steering_off_loses_the_object_when_h_leaves_the_planned_band(grasp: RollingGrasp) -> None:
    plant = EdgeRollPlant(quiet(math.radians(3.0)), grasp, np.random.default_rng(0))
    state = straight(plant, 600.0, dt_s=0.05)
    assert not state.object_held and state.lost_reason == LOST_BAND
    rate = math.cos(grasp.theta_rad) * SPEED_M_S * math.sin(math.radians(3.0))
    assert state.lost_at_s == pytest.approx((grasp.h0_m - grasp.h_min_m) / rate, abs=0.1)
    assert state.h_m < grasp.h_min_m


def test_a_grasp_outside_the_secure_set_is_lost_at_the_first_motion() -> None:
    insecure = planned_grasp(PARAMS, theta_rad=math.radians(45.0))  # the LP's theta > ~53 deg
    assert not insecure.secure
    plant = EdgeRollPlant(PARAMS, insecure, np.random.default_rng(0))
    assert plant.step(0.01, 0.0, 0.0, 0.0).object_held  # standing: nothing to lose yet
    state = straight(plant, 0.1)
    assert not state.object_held and state.lost_reason == LOST_INSECURE


def test_phi_below_the_rolling_bound_cannot_roll() -> None:
    low = planned_grasp(PARAMS, phi_rad=math.radians(10.0))
    assert low.secure and low.phi_rad < low.phi_lb_rad
    state = straight(EdgeRollPlant(PARAMS, low, np.random.default_rng(0)), 0.1)
    assert not state.object_held and state.lost_reason == LOST_NO_ROLL


def test_the_sign_of_phi_sets_the_rolling_direction(grasp: RollingGrasp) -> None:
    mirrored = planned_grasp(PARAMS, phi_rad=-grasp.phi_rad)
    forward = straight(EdgeRollPlant(PARAMS, mirrored, np.random.default_rng(0)), 0.1)
    assert not forward.object_held and forward.lost_reason == LOST_NO_ROLL
    backward = EdgeRollPlant(PARAMS, mirrored, np.random.default_rng(0))
    assert straight(backward, 5.0, speed_m_s=-SPEED_M_S).object_held
    assert straight(EdgeRollPlant(PARAMS, grasp, np.random.default_rng(0)), 5.0).object_held


class IntegralSteering:
    """u = Ki * integral (h - h0) dt, limited to +-17 deg (anti-windup: the integral is clamped)."""

    def __init__(self, params: EdgeRollParams, h0_m: float) -> None:
        self.h0_m = h0_m
        self.limit_rad = params.steering.arm_limit_rad
        self.u_rad = 0.0

    def update(self, h_m: float, dt_s: float) -> float:
        u = self.u_rad + KI_RAD_PER_M_S * (h_m - self.h0_m) * dt_s
        self.u_rad = min(max(u, -self.limit_rad), self.limit_rad)
        return self.u_rad


def swings(grasp: RollingGrasp, forward_m: float, left_m: float) -> tuple[float, float]:
    """Largest |h - h0| in the first and in the last quarter of 15.9 m straight, integral
    steering without delay or noise (3 deg misalignment)."""
    params = quiet(math.radians(3.0))
    base = dataclasses.replace(params.base, reach_forward_m=forward_m, reach_left_m=left_m)
    plant = EdgeRollPlant(dataclasses.replace(params, base=base), grasp, np.random.default_rng(0))
    controller = IntegralSteering(params, grasp.h0_m)
    left, right = params.base.wheel_speeds(SPEED_M_S, 0.0)
    errors = []
    dt_s = 0.01
    for _ in range(round(PAPER_DISTANCE_M / SPEED_M_S / dt_s)):
        arm_rad = controller.update(plant.state.h_m, dt_s)
        errors.append(abs(plant.step(dt_s, left, right, arm_rad).h_m - grasp.h0_m))
    assert plant.state.object_held
    quarter = len(errors) // 4
    return max(errors[:quarter]), max(errors[-quarter:])


def test_the_integral_loop_alone_neither_damps_nor_grows(grasp: RollingGrasp) -> None:
    """E on M3's axis (no reach): h'' = -cos(theta) v Ki (h - h0) for small gamma, an undamped
    oscillator; the plant has no damping of its own."""
    first, last = swings(grasp, 0.0, 0.0)
    assert last == pytest.approx(first, rel=0.15)


def test_a_trailing_reach_damps_the_loop_and_a_leading_one_drives_it(grasp: RollingGrasp) -> None:
    """dh/dt gets cos(theta) x_e alpha', and alpha' = Ki (h - h0): a P term, of the sign of -x_e."""
    first, last = swings(grasp, 0.0, 0.0)
    trailing = swings(grasp, -0.05, 0.0)
    assert trailing[1] < 0.5 * trailing[0]  # decays
    leading = swings(grasp, 0.05, 0.0)
    assert leading[1] > 2.0 * last  # grows until the arm's limit caps it


def test_base_kinematics_close_the_rectangle(grasp: RollingGrasp) -> None:
    plant = EdgeRollPlant(PARAMS, grasp, np.random.default_rng(0))
    dt_s = 0.01
    for leg in rectangle_legs(PARAMS.path, 1):
        left, right = leg.wheel_speeds(PARAMS.base, SPEED_M_S)
        for _ in range(round(leg.length_m / SPEED_M_S / dt_s)):
            plant.step(dt_s, left, right, 0.0)
    s = plant.state
    radius_m = PARAMS.path.turn_radius_m
    assert (s.x_m, s.y_m) == pytest.approx((0.0, 0.0), abs=0.01)
    assert s.heading_rad == pytest.approx(2 * math.pi, abs=0.01)
    corners = rectangle_corners(PARAMS.path)
    perimeter_m = sum(math.dist(corners[i], corners[i - 1]) for i in range(4))
    assert s.distance_m == pytest.approx(perimeter_m - (8 - 2 * math.pi) * radius_m, abs=0.01)


def test_phi_and_theta_are_part_of_the_state_and_stay_put(grasp: RollingGrasp) -> None:
    plant = EdgeRollPlant(PARAMS, grasp, np.random.default_rng(3))
    state = straight(plant, 5.0)
    assert (state.theta_rad, state.phi_rad) == (grasp.theta_rad, grasp.phi_rad)


def test_no_centring_term_in_the_plant_or_its_config() -> None:
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in [
        *sorted((root / "plant" / "ckbot").glob("*.py")),
        root / "plant/config/edge_roll.toml",
    ]:
        text = path.read_text().lower()
        assert "centering" not in text and "centring" not in text, path
