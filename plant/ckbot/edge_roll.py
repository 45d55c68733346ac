"""Edge-rolling mobile manipulator (seed 000, section VI-B): base, steering arm, rolling object.

Kinematic plant. Inputs each step: wheel speeds of M1 (left) and M2 (right) in rad/s, positive
driving that side forward (a mirrored wheel module's sign is the bench's business), and the
steering arm angle of M3 in rad, positive counter-clockwise seen from above.

Frames: world x, y on the floor, heading psi counter-clockwise from +x.

Base (differential drive, wheel radius r, track W):
    v = r (w_L + w_R) / 2,   psi_dot = r (w_R - w_L) / W            (integrated as exact arcs)

Object heading. The effector points along psi_e = psi_b + alpha. The object rolls on its edge
with heading psi_o = psi_e + delta: it turns with the effector, apart from a misalignment
delta = delta0 + n(s), a fixed initial error plus floor/contact heading noise n, an
Ornstein-Uhlenbeck process in the distance rolled s (std sigma, correlation length l_n).
    gamma = psi_o - psi_b = alpha + delta

Axial slide (helical path). The object rolls along psi_o while the effector moves along psi_b;
the ground contact G does not slip sideways, so the effector slides over the object. The
relative velocity v sin(gamma) is horizontal and perpendicular to the rolling direction, i.e.
along the ground projection of the object's axis; its component along the axis (tilted theta
from the ground) is v sin(gamma) cos(theta). Positive gamma slides the object up through the
effector (seed 000: "positive gamma results in the object sliding up"), which moves the contact
toward the bottom face and so decreases h:
    dh/dt = -cos(theta) * v * sin(gamma) - |v| * (h - h0) / l_c
The second term (assumed, weak: l_c ~ 1 m) is the effector geometry's slight pull back toward
the nominal grasp while rolling; it damps the otherwise marginal I-controlled loop and, with a
few degrees of misalignment, still lets the grasp run away after ~10 s (fig. 12b). With the
paper's u = Ki * integral(h - h0) and u > 0 turning the arm counter-clockwise, h > h0 gives
alpha > 0, gamma > 0 and dh/dt < 0: negative feedback, as on the robot.

The grasp is lost when h leaves [h_min, h_max]; from then on h and gamma are frozen.
Not modelled: the object's drag on the wheels, lateral effector motion from the base's yaw rate
and from the arm's own rotation rate, tipping.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from canbench.plant.ckbot.params import (
    ParameterError,
    build,
    load_config,
    require_positive,
    section,
)


@dataclass(frozen=True)
class BaseParams:
    wheel_radius_m: float
    track_width_m: float
    effector_offset_m: float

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
class ObjectParams:
    radius_m: float
    length_m: float
    tilt_rad: float

    def __post_init__(self) -> None:
        require_positive("object", radius_m=self.radius_m, length_m=self.length_m)

    @property
    def perimeter_m(self) -> float:
        return 2.0 * math.pi * self.radius_m


@dataclass(frozen=True)
class GraspParams:
    h0_m: float
    h_min_m: float
    h_max_m: float
    centering_length_m: float

    def __post_init__(self) -> None:
        if not self.h_min_m < self.h0_m < self.h_max_m:
            raise ParameterError("grasp needs h_min_m < h0_m < h_max_m")
        require_positive("grasp", centering_length_m=self.centering_length_m)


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
            raise ParameterError("path turn_radius_m is too large for the rectangle")


@dataclass(frozen=True)
class EdgeRollParams:
    base: BaseParams
    object: ObjectParams
    grasp: GraspParams
    disturbance: DisturbanceParams
    sensing: SensingParams
    steering: SteeringParams
    path: PathParams


_SECTIONS: Final = {
    "base": BaseParams,
    "object": ObjectParams,
    "grasp": GraspParams,
    "disturbance": DisturbanceParams,
    "sensing": SensingParams,
    "steering": SteeringParams,
    "path": PathParams,
}


def load_edge_roll_params(path: Path | None = None) -> EdgeRollParams:
    """Parameters from the shipped edge_roll.toml (or from `path`)."""
    config = load_config("edge_roll.toml", path)
    parts: dict[str, Any] = {
        name: build(cls, section(config, name), name) for name, cls in _SECTIONS.items()
    }
    return EdgeRollParams(**parts)


@dataclass(frozen=True)
class EdgeRollState:
    """Plant truth; `h_m` reaches firmware only through `measured_h_m()` (motion capture)."""

    time_s: float
    x_m: float
    y_m: float
    heading_rad: float  # base heading, counter-clockwise from +x, unwrapped
    distance_m: float  # path length travelled by the base centre
    speed_m_s: float
    arm_angle_rad: float
    misalignment_rad: float  # delta: object heading minus effector heading
    gamma_rad: float  # object heading minus base heading
    h_m: float
    object_held: bool
    lost_at_s: float | None
    lost_at_distance_m: float | None

    @property
    def object_heading_rad(self) -> float:
        return self.heading_rad + self.gamma_rad


class EdgeRollPlant:
    """Step with the wheel speeds and the arm angle; read `state`."""

    def __init__(self, params: EdgeRollParams, rng: np.random.Generator) -> None:
        self.params = params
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
            h_m=params.grasp.h0_m,
            object_held=True,
            lost_at_s=None,
            lost_at_distance_m=None,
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
        time_s = s.time_s + dt_s
        if held:
            gamma_rad = arm_angle_rad + misalignment
            h_m = self._slide(s.h_m, speed_m_s, gamma_rad, dt_s)
            grasp = self.params.grasp
            if not grasp.h_min_m <= h_m <= grasp.h_max_m:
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
            object_held=held,
            lost_at_s=lost_at_s,
            lost_at_distance_m=lost_at_m,
        )
        return self.state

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

    def _slide(self, h_m: float, speed_m_s: float, gamma_rad: float, dt_s: float) -> float:
        """h_next = h0 + (h - h0) e^(-|v| dt / l_c) - cos(theta) v sin(gamma) dt."""
        grasp = self.params.grasp
        centering = math.exp(-abs(speed_m_s) * dt_s / grasp.centering_length_m)
        helical_m = math.cos(self.params.object.tilt_rad) * speed_m_s * math.sin(gamma_rad) * dt_s
        return grasp.h0_m + (h_m - grasp.h0_m) * centering - helical_m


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
@dataclass(frozen=True)
class Leg:
    """One piece of the path: a straight (yaw_change_rad = 0) or an arc of length_m."""

    length_m: float
    yaw_change_rad: float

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
        raise ParameterError(f"laps must be >= 1, got {laps}")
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
