"""A CKBot wheel (motor-mode) module: continuous rotation, encoder and current sense.

HAL view. Actuator: `set_drive(duty, enabled)`, duty in [-1, 1]; positive duty turns the
output shaft positive (counter-clockwise seen from the module's face). Sensors:
`encoder_count()` (signed, unbounded, counts_per_rev per output revolution; the firmware's
motor mode differentiates it for RPM, commanded as RPM x 45) and `current_sense_v()`.
No joint limit. The wheel-ground load is lumped into load_inertia_kg_m2 (plus an optional
external torque in `step`).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from canbench.plant.ckbot.current_sense import CurrentSense, CurrentSenseParams
from canbench.plant.ckbot.encoder import Encoder, EncoderParams
from canbench.plant.ckbot.gearmotor import DriveCommand, GearmotorParams, step_shaft_speed
from canbench.plant.config_file import PLANT_PARAMETERS, ConfigFile, require_positive


@dataclass(frozen=True)
class WheelShaftParams:
    load_inertia_kg_m2: float

    def __post_init__(self) -> None:
        require_positive("wheel.shaft", load_inertia_kg_m2=self.load_inertia_kg_m2)


@dataclass(frozen=True)
class WheelModuleParams:
    gearmotor: GearmotorParams
    shaft: WheelShaftParams
    encoder: EncoderParams
    current_sense: CurrentSenseParams


def load_wheel_params(path: Path | None = None) -> WheelModuleParams:
    """Wheel-module parameters from the shipped ckbot.toml (or from `path`)."""
    config = ConfigFile.read(PLANT_PARAMETERS, "ckbot.toml", path)
    return WheelModuleParams(
        gearmotor=config.build(GearmotorParams, "wheel.gearmotor"),
        shaft=config.build(WheelShaftParams, "wheel.shaft"),
        encoder=config.build(EncoderParams, "wheel.encoder"),
        current_sense=config.build(CurrentSenseParams, "wheel.current_sense"),
    )


class WheelState:
    """Plant truth (for benches, logs and tests, not for firmware)."""

    def __init__(
        self,
        angle_rad: float = 0.0,
        speed_rad_s: float = 0.0,
        motor_torque_nm: float = 0.0,
        current_a: float = 0.0,
    ) -> None:
        self.angle_rad = angle_rad  # unwrapped
        self.speed_rad_s = speed_rad_s
        self.motor_torque_nm = motor_torque_nm
        self.current_a = current_a


class WheelModule:
    def __init__(self, params: WheelModuleParams, rng: np.random.Generator) -> None:
        self.params = params
        self.state = WheelState()
        self.command = DriveCommand()
        self.encoder = Encoder(params.encoder)
        self.current_sense = CurrentSense(params.current_sense, rng)

    def set_drive(self, duty: float, enabled: bool = True) -> None:
        """PWM duty in [-1, 1] (DriveCommandError outside) and the bridge enable line."""
        self.command = DriveCommand(float(duty), bool(enabled))

    def encoder_count(self) -> int:
        return self.encoder.count(self.state.angle_rad)

    def current_sense_v(self) -> float:
        return self.current_sense.sample_v(self.state.current_a)

    def step(self, dt_s: float, external_torque_nm: float = 0.0) -> None:
        """omega from gearmotor.step_shaft_speed (implicit); theta_next = theta + dt * omega."""
        require_positive("WheelModule.step", dt_s=dt_s)
        gear = self.params.gearmotor
        inertia = gear.reflected_inertia_kg_m2 + self.params.shaft.load_inertia_kg_m2
        shaft = step_shaft_speed(
            gear, self.command, inertia, self.state.speed_rad_s, external_torque_nm, dt_s
        )
        self.state = WheelState(
            self.state.angle_rad + dt_s * shaft.speed_rad_s,
            shaft.speed_rad_s,
            shaft.motor_torque_nm,
            gear.current_a(shaft.motor_torque_nm),
        )
