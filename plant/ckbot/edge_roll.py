"""Edge-rolling mobile manipulator (seed 000, s.VI-B): base, steering arm, rolling object.

Kinematic, quasi-static plant (s.III: "highly overdamped", momentum negligible). Inputs each
step: wheel speeds of M1 (left) and M2 (right) in rad/s, positive driving that side forward,
and the steering arm angle alpha of M3 in rad, positive counter-clockwise seen from above.
Frames: world x, y on the floor, headings counter-clockwise from +x. There is no term here
that the paper's kinematics and contact model do not give: no pull of h toward h0.

Base (differential drive, wheel radius r_w, track W):
    v = r_w (w_L + w_R) / 2,   psi_b' = r_w (w_R - w_L) / W              (exact arcs)

Object heading (s.VI-B, fig. 10(b)). The effector grasps the object in torque closure (s.V-A),
so the object's heading turns with the effector, psi_e = psi_b + alpha, apart from a
misalignment delta = delta0 + n(s): a fixed initial error plus floor/contact heading noise n,
an Ornstein-Uhlenbeck process in the distance rolled s (std sigma, correlation length l_n).
    psi_o = psi_b + gamma,   gamma = alpha + delta

Axial slide (s.VI-B "helical path"; s.V-A: no closure along the axis). The ground contact G
rolls along psi_o and does not slip sideways (mu_G holds it, s.V-A); the effector point E,
carried by the base, moves with velocity v_E. The component of v_E across the rolling line,
l_o = (-sin psi_o, cos psi_o), is horizontal and along the ground projection of the axis; the
effector slides along the axis by its component cos(theta) there:
    dh/dt = cos(theta) (v_E . l_o)
E sits at arm reach (x_e forward, y_e left) from M3's vertical axis at the base centre,
rotated by psi_b + alpha, so
    v_E = v t_b + (psi_b' + alpha') z x R(psi_b + alpha) (x_e, y_e)
    v_E . l_o = -v sin(gamma) + (psi_b' + alpha') (x_e cos(delta) + y_e sin(delta))
The first term is the paper's: positive gamma slides the object up (h falls). The second is
the arm's geometry: a reach along the direction of travel (x_e != 0) swings E sideways when
the base yaws or the arm turns; with alpha' = Ki (h - h0) from the integral controller it
acts like a proportional term, damping for x_e < 0 (E behind M3's axis), anti-damping for
x_e > 0. With the reach across the base (x_e = 0) it is y_e alpha' sin(delta), second order.
Nothing else restores h: the grasp lacks closure along the axis (s.V-A), friction at A and B
only resists the slide the G contact imposes, and theta and phi are held by the effector.

Grasp (s.V): (h, theta, phi). theta and phi are set by the effector's pose and stay constant
on this robot (a 1-DOF arm about the vertical cannot tilt or roll the effector about the
object's axis); h moves by the slide. The grasp holds while h stays in the band in which the
planner (tools/planning, s.V-A) finds (h, theta, phi) secure; the object rolls in the desired
contact mode only if phi_lb <= |phi| <= phi_roll and the sign of phi matches the rolling
direction (s.V-B, fig. 6: phi > 0 rolls the object forward here). A grasp outside either set
is lost at the first motion; otherwise it is lost when h leaves the band. From then on h and
gamma are frozen.

Not modelled: the object's drag on the wheels, tipping, the change of theta with h that a
rigid effector at a fixed height would force (the effector's compliance is taken to absorb it).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from canbench.plant.config_file import PLANT_PARAMETERS, ConfigError, ConfigFile, require_positive


@dataclass(frozen=True)
class BaseParams:
    wheel_radius_m: float
    track_width_m: float
    reach_forward_m: float  # x_e: the grasp point E ahead of M3's axis, arm straight
    reach_left_m: float  # y_e: E to the left of M3's axis

    def __post_init__(self) -> None:
        require_positive(
            "base", wheel_radius_m=self.wheel_radius_m, track_width_m=self.track_width_m
        )

    def body_speeds(self, left_wheel_rad_s: float, right_wheel_rad_s: float) -> tuple[float, float]:
        """(v in m/s, yaw rate in rad/s) from the wheel speeds."""
        speed_m_s = self.wheel_radius_m * (left_wheel_rad_s + right_wheel_rad_s) / 2.0
        yaw_rate_rad_s = self.wheel_radius_m * (right_wheel_rad_s - left_wheel_rad_s)
        return speed_m_s, yaw_rate_rad_s / self.track_width_m

    def wheel_speeds(self, speed_m_s: float, yaw_rate_rad_s: float) -> tuple[float, float]:
        """(left, right) wheel speeds in rad/s for a body speed and yaw rate: the inverse."""
        half_track_m = self.track_width_m / 2.0
        left = (speed_m_s - yaw_rate_rad_s * half_track_m) / self.wheel_radius_m
        right = (speed_m_s + yaw_rate_rad_s * half_track_m) / self.wheel_radius_m
        return left, right


@dataclass(frozen=True)
class CylinderParams:
    radius_m: float
    length_m: float

    def __post_init__(self) -> None:
        require_positive("object", radius_m=self.radius_m, length_m=self.length_m)

    @property
    def perimeter_m(self) -> float:
        return 2.0 * math.pi * self.radius_m


@dataclass(frozen=True)
class EffectorParams:
    """The effector and its contacts, as the grasp planner (s.V) takes them."""

    contact_spacing_m: float  # d: A at station h, B at h + d
    aperture_rad: float  # psi_A = psi_B, the planar wrench cones' aperture
    mu_a: float
    mu_b: float
    mu_ground: float

    def __post_init__(self) -> None:
        require_positive("effector", aperture_rad=self.aperture_rad)
        if min(self.contact_spacing_m, self.mu_a, self.mu_b, self.mu_ground) < 0.0:
            raise ConfigError("effector: d and the friction coefficients must be >= 0")


@dataclass(frozen=True)
class RollingGrasp:
    """The planned grasp and the sets it must stay in (from tools/planning, s.V)."""

    h0_m: float
    theta_rad: float
    phi_rad: float
    secure: bool  # (h0, theta, phi) is in the secure set
    h_min_m: float  # the band of h in which (h, theta, phi) stays secure
    h_max_m: float
    phi_lb_rad: float  # rolling needs phi_lb <= |phi| <= phi_roll (s.V-B)
    phi_roll_rad: float

    def __post_init__(self) -> None:
        if self.secure and not self.h_min_m <= self.h0_m <= self.h_max_m:
            raise ConfigError("grasp: a secure grasp needs h_min_m <= h0_m <= h_max_m")

    def rolls_forward(self) -> bool:
        """phi in the rolling window, positive: the object rolls the way the base drives."""
        return self.phi_lb_rad <= self.phi_rad <= self.phi_roll_rad

    def rolls_backward(self) -> bool:
        return self.phi_lb_rad <= -self.phi_rad <= self.phi_roll_rad


@dataclass(frozen=True)
class DisturbanceParams:
    initial_misalignment_rad: float
    initial_misalignment_std_rad: float
    heading_noise_std_rad: float
    heading_noise_length_m: float

    def __post_init__(self) -> None:
        require_positive("disturbance", heading_noise_length_m=self.heading_noise_length_m)


@dataclass(frozen=True)
class SensingParams:
    motion_capture_noise_std_m: float


@dataclass(frozen=True)
class SteeringParams:
    arm_limit_rad: float


@dataclass(frozen=True)
class PathParams:
    width_m: float
    height_m: float
    turn_radius_m: float

    def __post_init__(self) -> None:
        require_positive(
            "path", width_m=self.width_m, height_m=self.height_m, turn_radius_m=self.turn_radius_m
        )
        if 2.0 * self.turn_radius_m > min(self.width_m, self.height_m):
            raise ConfigError("path turn_radius_m is too large for the rectangle")


@dataclass(frozen=True)
class EdgeRollParams:
    base: BaseParams
    object: CylinderParams
    effector: EffectorParams
    disturbance: DisturbanceParams
    sensing: SensingParams
    steering: SteeringParams
    path: PathParams


_SECTIONS: Final = {
    "base": BaseParams,
    "object": CylinderParams,
    "effector": EffectorParams,
    "disturbance": DisturbanceParams,
    "sensing": SensingParams,
    "steering": SteeringParams,
    "path": PathParams,
}


def load_edge_roll_params(path: Path | None = None) -> EdgeRollParams:
    """Parameters from the shipped edge_roll.toml (or from `path`)."""
    config = ConfigFile.read(PLANT_PARAMETERS, "edge_roll.toml", path)
    parts: dict[str, Any] = {name: config.build(cls, name) for name, cls in _SECTIONS.items()}
    return EdgeRollParams(**parts)


LOST_BAND: Final = "h left the secure band"
LOST_INSECURE: Final = "the grasp is not in the secure set"
LOST_NO_ROLL: Final = "phi outside the rolling window for this direction"


class EdgeRollState:
    """Plant truth; `h_m` reaches firmware only through `measured_h_m()` (motion capture)."""

    def __init__(
        self,
        time_s: float,
        x_m: float,
        y_m: float,
        heading_rad: float,
        distance_m: float,
        speed_m_s: float,
        arm_angle_rad: float,
        misalignment_rad: float,
        gamma_rad: float,
        h_m: float,
        theta_rad: float,
        phi_rad: float,
        object_held: bool,
        lost_at_s: float | None,
        lost_at_distance_m: float | None,
        lost_reason: str | None,
    ) -> None:
        self.time_s = time_s
        self.x_m = x_m
        self.y_m = y_m
        self.heading_rad = heading_rad  # base heading, counter-clockwise from +x, unwrapped
        self.distance_m = distance_m  # path length travelled by the base centre
        self.speed_m_s = speed_m_s
        self.arm_angle_rad = arm_angle_rad
        self.misalignment_rad = misalignment_rad  # delta: object heading minus effector heading
        self.gamma_rad = gamma_rad  # object heading minus base heading
        self.h_m = h_m
        self.theta_rad = theta_rad
        self.phi_rad = phi_rad
        self.object_held = object_held
        self.lost_at_s = lost_at_s
        self.lost_at_distance_m = lost_at_distance_m
        self.lost_reason = lost_reason


class EdgeRollPlant:
    """Step with the wheel speeds and the arm angle; read `state`."""

    def __init__(
        self, params: EdgeRollParams, grasp: RollingGrasp, rng: np.random.Generator
    ) -> None:
        self.params = params
        self.grasp = grasp
        self._noise_rng, self._sensor_rng = rng.spawn(2)
        disturbance = params.disturbance
        delta0 = disturbance.initial_misalignment_rad + float(
            rng.normal(0.0, disturbance.initial_misalignment_std_rad)
        )
        self._initial_misalignment_rad = delta0
        self._heading_noise_rad = float(rng.normal(0.0, disturbance.heading_noise_std_rad))
        misalignment = delta0 + self._heading_noise_rad
        self.state = EdgeRollState(
            time_s=0.0,
            x_m=0.0,
            y_m=0.0,
            heading_rad=0.0,
            distance_m=0.0,
            speed_m_s=0.0,
            arm_angle_rad=0.0,
            misalignment_rad=misalignment,
            gamma_rad=misalignment,
            h_m=grasp.h0_m,
            theta_rad=grasp.theta_rad,
            phi_rad=grasp.phi_rad,
            object_held=True,
            lost_at_s=None,
            lost_at_distance_m=None,
            lost_reason=None,
        )

    def measured_h_m(self) -> float:
        """Motion-capture reading of h, with its noise (what the steering controller sees)."""
        std_m = self.params.sensing.motion_capture_noise_std_m
        noise_m = float(self._sensor_rng.normal(0.0, std_m)) if std_m > 0.0 else 0.0
        return self.state.h_m + noise_m

    def step(
        self,
        dt_s: float,
        left_wheel_rad_s: float,
        right_wheel_rad_s: float,
        arm_angle_rad: float,
    ) -> EdgeRollState:
        require_positive("EdgeRollPlant.step", dt_s=dt_s)
        s = self.state
        speed_m_s, yaw_rate_rad_s = self.params.base.body_speeds(
            left_wheel_rad_s, right_wheel_rad_s
        )
        x_m, y_m, heading_rad = _integrate_arc(s, speed_m_s, yaw_rate_rad_s, dt_s)
        rolled_m = abs(speed_m_s) * dt_s
        misalignment = self._initial_misalignment_rad + self._advance_noise(rolled_m)
        h_m, gamma_rad = s.h_m, s.gamma_rad
        held, lost_at_s, lost_at_m = s.object_held, s.lost_at_s, s.lost_at_distance_m
        reason = s.lost_reason
        time_s = s.time_s + dt_s
        if held:
            gamma_rad = arm_angle_rad + misalignment
            arm_rate_rad_s = (arm_angle_rad - s.arm_angle_rad) / dt_s
            h_m = s.h_m + dt_s * self._slide_rate_m_s(
                speed_m_s, yaw_rate_rad_s + arm_rate_rad_s, gamma_rad, misalignment
            )
            reason = self._loss(h_m, speed_m_s)
            if reason is not None:
                held, lost_at_s, lost_at_m = False, time_s, s.distance_m + rolled_m
        self.state = EdgeRollState(
            time_s=time_s,
            x_m=x_m,
            y_m=y_m,
            heading_rad=heading_rad,
            distance_m=s.distance_m + rolled_m,
            speed_m_s=speed_m_s,
            arm_angle_rad=arm_angle_rad,
            misalignment_rad=misalignment,
            gamma_rad=gamma_rad,
            h_m=h_m,
            theta_rad=s.theta_rad,
            phi_rad=s.phi_rad,
            object_held=held,
            lost_at_s=lost_at_s,
            lost_at_distance_m=lost_at_m,
            lost_reason=reason,
        )
        return self.state

    def _loss(self, h_m: float, speed_m_s: float) -> str | None:
        """Why the grasp is lost now, or None: s.V's secure set and rolling window."""
        g = self.grasp
        if speed_m_s == 0.0:
            return None
        if not g.secure:
            return LOST_INSECURE
        if not (g.rolls_forward() if speed_m_s > 0.0 else g.rolls_backward()):
            return LOST_NO_ROLL
        if not g.h_min_m <= h_m <= g.h_max_m:
            return LOST_BAND
        return None

    def _slide_rate_m_s(
        self, speed_m_s: float, turn_rate_rad_s: float, gamma_rad: float, delta_rad: float
    ) -> float:
        """dh/dt = cos(theta) (-v sin(gamma) + (psi_b' + alpha') r_x), with the reach across
        the rolling line r_x = x_e cos(delta) + y_e sin(delta) (module docstring)."""
        base = self.params.base
        reach_m = base.reach_forward_m * math.cos(delta_rad) + base.reach_left_m * math.sin(
            delta_rad
        )
        across_m_s = -speed_m_s * math.sin(gamma_rad) + turn_rate_rad_s * reach_m
        return math.cos(self.grasp.theta_rad) * across_m_s

    def _advance_noise(self, rolled_m: float) -> float:
        """Exact OU step in distance: n' = n e^(-ds/l) + sigma sqrt(1 - e^(-2 ds/l)) N(0,1)."""
        if rolled_m == 0.0:
            return self._heading_noise_rad
        d = self.params.disturbance
        decay = math.exp(-rolled_m / d.heading_noise_length_m)
        kick = d.heading_noise_std_rad * math.sqrt(1.0 - decay * decay)
        self._heading_noise_rad = self._heading_noise_rad * decay + kick * float(
            self._noise_rng.standard_normal()
        )
        return self._heading_noise_rad


def _integrate_arc(
    s: EdgeRollState, speed_m_s: float, yaw_rate_rad_s: float, dt_s: float
) -> tuple[float, float, float]:
    """Exact unicycle motion for constant v and yaw rate over dt (an arc, or a line)."""
    dpsi = yaw_rate_rad_s * dt_s
    heading = s.heading_rad + dpsi
    if abs(dpsi) < 1e-9:
        mid = s.heading_rad + 0.5 * dpsi
        return (
            s.x_m + speed_m_s * dt_s * math.cos(mid),
            s.y_m + speed_m_s * dt_s * math.sin(mid),
            heading,
        )
    radius_m = speed_m_s / yaw_rate_rad_s
    x_m = s.x_m + radius_m * (math.sin(heading) - math.sin(s.heading_rad))
    y_m = s.y_m - radius_m * (math.cos(heading) - math.cos(s.heading_rad))
    return x_m, y_m, heading


# -- the square of fig. 12 ----------------------------------------------------------------------
class Leg:
    """One piece of the path: a straight (yaw_change_rad = 0) or an arc of length_m."""

    def __init__(self, length_m: float, yaw_change_rad: float) -> None:
        self.length_m = length_m
        self.yaw_change_rad = yaw_change_rad

    def wheel_speeds(self, base: BaseParams, speed_m_s: float) -> tuple[float, float]:
        """(left, right) wheel speeds in rad/s to drive this leg at speed_m_s."""
        yaw_rate_rad_s = speed_m_s * self.yaw_change_rad / self.length_m
        return base.wheel_speeds(speed_m_s, yaw_rate_rad_s)


def rectangle_corners(path: PathParams) -> list[tuple[float, float]]:
    """Corners (x, y) in m of the rectangle, counter-clockwise from the start at the origin.

    The base starts at (0, 0) heading +x; the rectangle lies at y >= 0.
    """
    return [(0.0, 0.0), (path.width_m, 0.0), (path.width_m, path.height_m), (0.0, path.height_m)]


def rectangle_legs(path: PathParams, laps: int = 1) -> list[Leg]:
    """Legs driving counter-clockwise around the rectangle, corners rounded by turn_radius_m.

    The first leg starts at (turn_radius_m, 0) heading +x; one lap is
    2 (width + height) - (8 - 2 pi) turn_radius metres long.
    """
    if laps < 1:
        raise ConfigError(f"laps must be >= 1, got {laps}")
    radius_m = path.turn_radius_m
    arc = Leg(0.5 * math.pi * radius_m, 0.5 * math.pi)
    lap = [
        Leg(path.width_m - 2.0 * radius_m, 0.0),
        arc,
        Leg(path.height_m - 2.0 * radius_m, 0.0),
        arc,
        Leg(path.width_m - 2.0 * radius_m, 0.0),
        arc,
        Leg(path.height_m - 2.0 * radius_m, 0.0),
        arc,
    ]
    return lap * laps
