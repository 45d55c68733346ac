"""Parameters of the scrollic gripper plant, loaded from `plant/config/gripper.toml`.

Geometry and the relations the sensors rely on (x across the jaw, y away from the palm, the
palm surface at y = 0; the fingers are mirror images about x = 0):

    R = roller_diameter / 2,   r = pinion_radius,   k = pot_gear_ratio
    theta_s                      squeeze motor angle, 0 at full opening, positive closes
    w(theta_s) = w_open - 2 r theta_s                gap between the roller surfaces
    x_right = w / 2 + R,  x_left = -x_right          roller-centre x of each finger
    psi = psi_open + k theta_s                       pot shaft angle
    w(psi) = w_open - 2 r (psi - psi_open) / k       so a rising wiper voltage means closing

The stroke theta_s in [0, (w_open - w_closed) / (2 r)] must fit inside the pot's electrical
travel: checked at load time.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Final

from canbench.plant.config_file import PLANT_PARAMETERS, ConfigError, ConfigFile
from canbench.plant.motors import (
    AmplifierParams,
    DcMotorParams,
    load_amplifier_params,
    load_motor_params,
)
from canbench.plant.sensors.current_sensor import CurrentSensorParams
from canbench.plant.sensors.encoder import EncoderParams
from canbench.plant.sensors.potentiometer import PotentiometerParams

GRIPPER_TOML: Final = "gripper.toml"


class GripperConfigError(ConfigError):
    """The gripper configuration is incomplete or geometrically impossible."""


@dataclass(frozen=True)
class GripperGeometry:
    full_opening_m: float
    closed_clearance_m: float
    roller_diameter_m: float
    roller_length_m: float
    roller_mass_kg: float
    roller_spacing_m: float
    lower_roller_height_m: float
    pinion_radius_m: float
    finger_mass_kg: float
    pot_gear_ratio: float
    pot_angle_at_full_open_rad: float

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "pot_angle_at_full_open_rad" and getattr(self, f.name) <= 0.0:
                raise GripperConfigError(f"gripper geometry: {f.name} must be > 0")
        if self.closed_clearance_m >= self.full_opening_m:
            raise GripperConfigError("gripper geometry: closed clearance >= full opening")
        if self.roller_spacing_m <= self.roller_diameter_m:
            raise GripperConfigError("gripper geometry: rollers of a finger would overlap")
        if self.lower_roller_height_m <= self.roller_radius_m:
            raise GripperConfigError("gripper geometry: lower roller would cut into the palm")

    @property
    def roller_radius_m(self) -> float:
        return 0.5 * self.roller_diameter_m

    @property
    def upper_roller_height_m(self) -> float:
        return self.lower_roller_height_m + self.roller_spacing_m

    @property
    def squeeze_stroke_rad(self) -> float:
        """Motor angle from full opening to fully closed."""
        return (self.full_opening_m - self.closed_clearance_m) / (2.0 * self.pinion_radius_m)

    def width_from_squeeze_angle_m(self, squeeze_angle_rad: float) -> float:
        """w = w_open - 2 r theta_s."""
        return self.full_opening_m - 2.0 * self.pinion_radius_m * squeeze_angle_rad

    def finger_x_m(self, width_m: float) -> float:
        """Roller-centre x of the right finger (the left one is at -x)."""
        return 0.5 * width_m + self.roller_radius_m

    def pot_angle_rad(self, squeeze_angle_rad: float) -> float:
        """psi = psi_open + k theta_s."""
        return self.pot_angle_at_full_open_rad + self.pot_gear_ratio * squeeze_angle_rad


@dataclass(frozen=True)
class ContactParams:
    roller_friction: float
    palm_friction: float
    table_friction_coefficient: float
    gravity_m_s2: float


@dataclass(frozen=True)
class SolverParams:
    solver_period_s: float
    iterations: int
    collision_slop_m: float
    lever_length_m: float
    lever_inertia_kg_m2: float


@dataclass(frozen=True)
class GripperConfig:
    geometry: GripperGeometry
    contact: ContactParams
    solver: SolverParams
    squeeze_motor: DcMotorParams
    roller_motor: DcMotorParams
    potentiometer: PotentiometerParams
    encoder: EncoderParams
    squeeze_current_sensor: CurrentSensorParams
    roller_current_sensor: CurrentSensorParams
    amplifier: AmplifierParams

    def __post_init__(self) -> None:
        g, pot = self.geometry, self.potentiometer
        start = g.pot_angle_rad(0.0)
        end = g.pot_angle_rad(g.squeeze_stroke_rad)
        track_end = pot.track_start_rad + pot.electrical_travel_rad
        if not (pot.track_start_rad <= start and end <= track_end and end - start < 2 * math.pi):
            raise GripperConfigError(
                f"pot stroke {math.degrees(start):.0f}..{math.degrees(end):.0f} deg leaves the "
                f"track {math.degrees(pot.track_start_rad):.0f}..{math.degrees(track_end):.0f} deg"
            )
        if not self.solver.solver_period_s > 0.0:
            raise GripperConfigError("solver.solver_period_s must be positive")
        if g.finger_x_m(g.full_opening_m) >= self.solver.lever_length_m:
            raise GripperConfigError("solver.lever_length_m must exceed the finger stroke")


def _in_radians(config: ConfigFile, dotted: str, stem: str) -> dict[str, Any]:
    """The table at `dotted` with its `STEM_deg` key given as `STEM_rad`."""
    table = config.table(dotted)
    if f"{stem}_deg" not in table:
        raise config.error(dotted, f"missing keys {stem}_deg")
    table[f"{stem}_rad"] = math.radians(table.pop(f"{stem}_deg"))
    return table


def load_gripper_config(path: Path | None = None, motors_path: Path | None = None) -> GripperConfig:
    """Load gripper.toml and motors.toml (the shipped files unless paths are given)."""
    config = ConfigFile.read(PLANT_PARAMETERS, GRIPPER_TOML, path, GripperConfigError)
    geometry = _in_radians(config, "geometry", "pot_angle_at_full_open")
    pot = _in_radians(config, "potentiometer", "electrical_travel")
    parts: dict[str, Any] = {
        "geometry": config.build(GripperGeometry, "geometry", geometry),
        "contact": config.build(ContactParams, "contact"),
        "solver": config.build(SolverParams, "solver"),
        "squeeze_motor": load_motor_params("squeeze", motors_path),
        "roller_motor": load_motor_params("roller", motors_path),
        "potentiometer": config.build(PotentiometerParams, "potentiometer", pot),
        "encoder": config.build(EncoderParams, "encoder"),
        "squeeze_current_sensor": config.build(CurrentSensorParams, "current_sensor.squeeze"),
        "roller_current_sensor": config.build(CurrentSensorParams, "current_sensor.roller"),
        "amplifier": load_amplifier_params(motors_path),
    }
    try:
        return GripperConfig(**parts)
    except GripperConfigError as error:
        raise GripperConfigError(f"{config.source}: {error}") from None
