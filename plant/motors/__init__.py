"""Analytic models of the gripper's backdrivable direct-drive DC torque motors."""

from canbench.plant.motors.dc_motor import DcMotor, DcMotorState
from canbench.plant.motors.params import (
    AmplifierParams,
    DcMotorParams,
    MotorConfigError,
    load_amplifier_params,
    load_motor_params,
)

__all__ = [
    "AmplifierParams",
    "DcMotor",
    "DcMotorParams",
    "DcMotorState",
    "MotorConfigError",
    "load_amplifier_params",
    "load_motor_params",
]
