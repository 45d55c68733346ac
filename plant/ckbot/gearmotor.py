"""The DC gearmotor inside a CKBot module: H-bridge, motor, gear train, current limit.

Everything is expressed at the output shaft. With PWM duty d in [-1, 1] the bridge applies the
average voltage V = d * V_supply. The winding's electrical time constant L/R (0.1 ms with the
assumed values) is far below both the 1 ms plant step and the mechanical time constant
(J / c, about 7 ms), so the current is taken quasi-static, i = (V - Ke * N * omega) / R. At the
output this is the linear torque-speed line

    tau = tau_stall * d - c * omega,    c = tau_stall / omega_no_load,

and the module's current limit clips |tau| to torque_limit_nm. Disabled ("slack") the bridge is
open: no current, no torque, no back-EMF braking; only gear friction resists backdriving.
Enabled with d = 0 the bridge shorts the winding, which brakes at -c * omega.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from canbench.plant.config_file import ConfigError, require_positive


class DriveCommandError(ValueError):
    """A duty outside [-1, 1] (or not a finite number) was written to the motor driver."""


@dataclass(frozen=True)
class GearmotorParams:
    """Output-side figures of a gearmotor; motor constants are derived from them."""

    supply_voltage_v: float
    winding_resistance_ohm: float
    winding_inductance_h: float
    gear_ratio: float
    stall_torque_nm: float
    no_load_speed_rad_s: float
    torque_limit_nm: float
    friction_torque_nm: float
    viscous_damping_nm_s_rad: float
    rotor_inertia_kg_m2: float

    def __post_init__(self) -> None:
        require_positive(
            "gearmotor",
            supply_voltage_v=self.supply_voltage_v,
            winding_resistance_ohm=self.winding_resistance_ohm,
            gear_ratio=self.gear_ratio,
            stall_torque_nm=self.stall_torque_nm,
            no_load_speed_rad_s=self.no_load_speed_rad_s,
            torque_limit_nm=self.torque_limit_nm,
        )
        if not 0.0 < self.gear_efficiency <= 1.0:
            raise ConfigError(
                f"gearmotor figures imply a gear efficiency of {self.gear_efficiency:.3f}, "
                "outside (0, 1]"
            )

    @property
    def torque_constant_nm_a(self) -> float:
        """Kt = Ke (SI) from the no-load speed: V = Ke * N * omega_no_load."""
        return self.supply_voltage_v / (self.gear_ratio * self.no_load_speed_rad_s)

    @cached_property
    def gear_efficiency(self) -> float:
        """eta from the stall torque: tau_stall = N * eta * Kt * V / R."""
        stall_current_a = self.supply_voltage_v / self.winding_resistance_ohm
        motor_stall_nm = self.torque_constant_nm_a * stall_current_a
        return self.stall_torque_nm / (self.gear_ratio * motor_stall_nm)

    @property
    def back_emf_damping_nm_s_rad(self) -> float:
        """c = tau_stall / omega_no_load = N^2 * eta * Kt * Ke / R, the slope of the line."""
        return self.stall_torque_nm / self.no_load_speed_rad_s

    @property
    def reflected_inertia_kg_m2(self) -> float:
        """The rotor seen at the output: N^2 * J_rotor."""
        return self.gear_ratio**2 * self.rotor_inertia_kg_m2

    @property
    def electrical_time_constant_s(self) -> float:
        return self.winding_inductance_h / self.winding_resistance_ohm

    @cached_property
    def output_torque_per_amp_nm_a(self) -> float:
        """N * eta * Kt: output torque per winding ampere."""
        return self.gear_ratio * self.gear_efficiency * self.torque_constant_nm_a

    def current_a(self, output_torque_nm: float) -> float:
        """Winding current that produces `output_torque_nm`: i = tau / (N * eta * Kt)."""
        return output_torque_nm / self.output_torque_per_amp_nm_a


class DriveCommand:
    """What the module's MCU writes to its H-bridge: PWM duty and the enable line."""

    def __init__(self, duty: float = 0.0, enabled: bool = False) -> None:
        self.duty = duty
        self.enabled = enabled
        if not (math.isfinite(self.duty) and -1.0 <= self.duty <= 1.0):
            raise DriveCommandError(f"PWM duty must be within [-1, 1], got {self.duty}")


class TorqueLine:
    """The motor's output torque as an affine function of output speed: tau = a - c * omega."""

    def __init__(self, offset_nm: float, damping_nm_s_rad: float) -> None:
        self.offset_nm = offset_nm
        self.damping_nm_s_rad = damping_nm_s_rad

    def torque_nm(self, speed_rad_s: float) -> float:
        return self.offset_nm - self.damping_nm_s_rad * speed_rad_s


def torque_line(params: GearmotorParams, command: DriveCommand) -> TorqueLine:
    """The unlimited torque-speed line for this command (zero when slack)."""
    if not command.enabled:
        return TorqueLine(0.0, 0.0)
    # tau = tau_stall * d - c * omega
    return TorqueLine(params.stall_torque_nm * command.duty, params.back_emf_damping_nm_s_rad)


def limited_line(params: GearmotorParams, line: TorqueLine, speed_rad_s: float) -> TorqueLine:
    """The line itself, or the constant current-limited torque if it would exceed the limit."""
    torque_nm = line.torque_nm(speed_rad_s)
    if abs(torque_nm) <= params.torque_limit_nm:
        return line
    return TorqueLine(math.copysign(params.torque_limit_nm, torque_nm), 0.0)


class ShaftStep:
    def __init__(self, speed_rad_s: float, motor_torque_nm: float) -> None:
        self.speed_rad_s = speed_rad_s
        self.motor_torque_nm = motor_torque_nm


def step_shaft_speed(
    params: GearmotorParams,
    command: DriveCommand,
    inertia_kg_m2: float,
    speed_rad_s: float,
    external_torque_nm: float,
    dt_s: float,
) -> ShaftStep:
    """Next output speed of a shaft of total inertia J driven by the gearmotor.

    Implicit (backward Euler) in the damping terms, so stable for any dt:
        p = J * omega + dt * (a + tau_ext), Coulomb friction removes up to F * dt of |p|
        (sticking at zero), then omega_next = p / (J + dt * (c + b)).
    The motor torque a - c * omega_next is checked against the current limit; if it exceeds
    it, the step is redone with the constant limited torque.
    """
    line = torque_line(params, command)
    result = _implicit_step(params, line, inertia_kg_m2, speed_rad_s, external_torque_nm, dt_s)
    if abs(result.motor_torque_nm) > params.torque_limit_nm:
        clipped = TorqueLine(math.copysign(params.torque_limit_nm, result.motor_torque_nm), 0.0)
        result = _implicit_step(
            params, clipped, inertia_kg_m2, speed_rad_s, external_torque_nm, dt_s
        )
    return result


def _implicit_step(
    params: GearmotorParams,
    line: TorqueLine,
    inertia_kg_m2: float,
    speed_rad_s: float,
    external_torque_nm: float,
    dt_s: float,
) -> ShaftStep:
    momentum = inertia_kg_m2 * speed_rad_s + dt_s * (line.offset_nm + external_torque_nm)
    friction_impulse = params.friction_torque_nm * dt_s
    if abs(momentum) <= friction_impulse:
        momentum = 0.0
    else:
        momentum -= math.copysign(friction_impulse, momentum)
    damping = line.damping_nm_s_rad + params.viscous_damping_nm_s_rad
    speed_next = momentum / (inertia_kg_m2 + dt_s * damping)
    return ShaftStep(speed_next, line.torque_nm(speed_next))
