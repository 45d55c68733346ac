"""A CKBot servo module: gearmotor, +-90 degree joint with hard stops, pot, current sense.

HAL view. Actuator: `set_drive(duty, enabled)`, duty in [-1, 1] of the supply voltage,
positive duty drives the joint angle positive; enabled=False is "slack" (bridge open,
backdrivable). Sensors: `pot_voltage_v()` (1.5 V at -90 deg, 2.0 V at 0, 2.5 V at +90 deg) and
`current_sense_v()` (offset + gain * winding current; current is proportional to the motor's
output torque, positive when it drives the angle positive).

Mechanics. Standalone, the module integrates its own output shaft (reflected rotor plus a load
inertia) with `step(dt_s, external_torque_nm)`. In a multibody plant (whole_arm) the joint is
integrated by the physics engine instead: the plant asks for `torque_line()` before its step
and reports the joint back with `follow_joint()` after it; it never calls `step()`.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from canbench.plant.ckbot.current_sense import CurrentSense, CurrentSenseParams
from canbench.plant.ckbot.gearmotor import (
    DriveCommand,
    GearmotorParams,
    TorqueLine,
    limited_line,
    step_shaft_speed,
    torque_line,
)
from canbench.plant.ckbot.potentiometer import Potentiometer, PotentiometerParams
from canbench.plant.config_file import PLANT_PARAMETERS, ConfigFile, require_positive


@dataclass(frozen=True)
class JointParams:
    joint_limit_rad: float
    load_inertia_kg_m2: float

    def __post_init__(self) -> None:
        require_positive(
            "servo.joint",
            joint_limit_rad=self.joint_limit_rad,
            load_inertia_kg_m2=self.load_inertia_kg_m2,
        )


@dataclass(frozen=True)
class ServoModuleParams:
    gearmotor: GearmotorParams
    joint: JointParams
    potentiometer: PotentiometerParams
    current_sense: CurrentSenseParams


def load_servo_params(path: Path | None = None) -> ServoModuleParams:
    """Servo-module parameters from the shipped ckbot.toml (or from `path`)."""
    config = ConfigFile.read(PLANT_PARAMETERS, "ckbot.toml", path)
    return ServoModuleParams(
        gearmotor=config.build(GearmotorParams, "servo.gearmotor"),
        joint=config.build(JointParams, "servo.joint"),
        potentiometer=config.build(PotentiometerParams, "servo.potentiometer"),
        current_sense=config.build(CurrentSenseParams, "servo.current_sense"),
    )


class ServoState:
    """Plant truth (for benches, logs and tests, not for firmware)."""

    def __init__(
        self,
        angle_rad: float = 0.0,
        speed_rad_s: float = 0.0,
        motor_torque_nm: float = 0.0,
        current_a: float = 0.0,
        at_stop: bool = False,
    ) -> None:
        self.angle_rad = angle_rad
        self.speed_rad_s = speed_rad_s
        # delivered by the motor at the output, current-limited
        self.motor_torque_nm = motor_torque_nm
        self.current_a = current_a
        self.at_stop = at_stop  # resting against a hard stop


class ServoModule:
    """One CKBot servo module; see the module docstring for the HAL contract."""

    def __init__(
        self,
        params: ServoModuleParams,
        rng: np.random.Generator,
        initial_angle_rad: float = 0.0,
    ) -> None:
        self.params = params
        limit = params.joint.joint_limit_rad
        self.state = ServoState(angle_rad=min(max(initial_angle_rad, -limit), limit))
        self.command = DriveCommand()
        pot_rng, sense_rng = rng.spawn(2)
        self.potentiometer = Potentiometer(params.potentiometer, pot_rng)
        self.current_sense = CurrentSense(params.current_sense, sense_rng)

    # -- HAL side -----------------------------------------------------------------------------
    def set_drive(self, duty: float, enabled: bool = True) -> None:
        """PWM duty in [-1, 1] (DriveCommandError outside) and the bridge enable line."""
        self.command = DriveCommand(float(duty), bool(enabled))

    def go_slack(self) -> None:
        self.command = DriveCommand(0.0, False)

    def pot_voltage_v(self) -> float:
        return self.potentiometer.sample_v(self.state.angle_rad)

    def current_sense_v(self) -> float:
        return self.current_sense.sample_v(self.state.current_a)

    # -- standalone mechanics -----------------------------------------------------------------
    @property
    def total_inertia_kg_m2(self) -> float:
        return self.params.gearmotor.reflected_inertia_kg_m2 + self.params.joint.load_inertia_kg_m2

    def step(self, dt_s: float, external_torque_nm: float = 0.0) -> None:
        """Advance the output shaft by dt_s under the motor and an external torque.

        omega from gearmotor.step_shaft_speed (implicit), then theta_next = theta + dt * omega;
        a hard stop clamps theta to +-joint_limit and removes the outward speed (inelastic).
        """
        require_positive("ServoModule.step", dt_s=dt_s)
        gear = self.params.gearmotor
        shaft = step_shaft_speed(
            gear,
            self.command,
            self.total_inertia_kg_m2,
            self.state.speed_rad_s,
            external_torque_nm,
            dt_s,
        )
        limit = self.params.joint.joint_limit_rad
        angle = self.state.angle_rad + dt_s * shaft.speed_rad_s
        speed = shaft.speed_rad_s
        at_stop = abs(angle) >= limit
        if at_stop:
            angle = math.copysign(limit, angle)
            if speed * angle > 0.0:
                speed = 0.0
        motor_torque = shaft.motor_torque_nm
        if speed != shaft.speed_rad_s:  # stopped by the hard stop: the motor now stalls
            stalled = torque_line(gear, self.command).torque_nm(0.0)
            motor_torque = min(max(stalled, -gear.torque_limit_nm), gear.torque_limit_nm)
        self.state = ServoState(angle, speed, motor_torque, gear.current_a(motor_torque), at_stop)

    # -- multibody mechanics ------------------------------------------------------------------
    def torque_line(self) -> TorqueLine:
        """The torque line to apply this step, current limit decided at the present speed."""
        gear = self.params.gearmotor
        return limited_line(gear, torque_line(gear, self.command), self.state.speed_rad_s)

    def follow_joint(self, angle_rad: float, speed_rad_s: float, motor_torque_nm: float) -> None:
        """Take the joint state integrated by a multibody plant."""
        gear = self.params.gearmotor
        limit = self.params.joint.joint_limit_rad
        self.state = ServoState(
            angle_rad,
            speed_rad_s,
            motor_torque_nm,
            gear.current_a(motor_torque_nm),
            abs(angle_rad) >= limit - 1e-3,
        )
