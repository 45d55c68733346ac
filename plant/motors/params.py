"""Parameters of a brushed DC torque motor, loaded from `plant/config/motors.toml`."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Final

MOTORS_TOML: Final = "motors.toml"


class MotorConfigError(ValueError):
    """A motor parameter set is missing, unknown or physically impossible."""


@dataclass(frozen=True)
class DcMotorParams:
    """Constants of one DC torque motor (SI units, angles in radians at the motor shaft)."""

    name: str
    resistance_ohm: float
    inductance_h: float
    torque_constant_nm_a: float
    back_emf_v_s_rad: float
    rotor_inertia_kg_m2: float
    viscous_friction_nm_s_rad: float
    coulomb_friction_nm: float
    peak_torque_nm: float

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or value < 0:
                raise MotorConfigError(f"motor {self.name!r}: {f.name} must be a number >= 0")
        for positive in ("resistance_ohm", "inductance_h", "rotor_inertia_kg_m2", "peak_torque_nm"):
            if getattr(self, positive) <= 0:
                raise MotorConfigError(f"motor {self.name!r}: {positive} must be > 0")

    @property
    def electrical_time_constant_s(self) -> float:
        """tau_e = L / R."""
        return self.inductance_h / self.resistance_ohm

    @property
    def peak_current_a(self) -> float:
        """Current at which the torque saturates: i_peak = tau_peak / Kt."""
        return self.peak_torque_nm / self.torque_constant_nm_a

    @property
    def electrical_damping_nm_s_rad(self) -> float:
        """Damping of the back-EMF through a zero-volt (shorted) source: Kt * Ke / R."""
        return self.torque_constant_nm_a * self.back_emf_v_s_rad / self.resistance_ohm


def load_motor_params(name: str, path: Path | None = None) -> DcMotorParams:
    """Load the table `[name]` of motors.toml (the shipped file unless `path` is given)."""
    if path is None:
        text = resources.files("canbench.plant.config").joinpath(MOTORS_TOML).read_text()
    else:
        text = Path(path).read_text()
    tables = tomllib.loads(text)
    if name not in tables:
        raise MotorConfigError(f"no motor {name!r} in {MOTORS_TOML}; have {sorted(tables)}")
    table = dict(tables[name])
    table.pop("model", None)
    try:
        return DcMotorParams(name=name, **table)
    except TypeError as exc:
        raise MotorConfigError(f"motor {name!r}: {exc}") from None


@dataclass(frozen=True)
class AmplifierParams:
    """The servo amplifier's output stage as the motor sees it (H-bridge with body diodes)."""

    supply_v: float
    diode_drop_v: float

    def __post_init__(self) -> None:
        if not self.supply_v > 0 or self.diode_drop_v < 0:
            raise MotorConfigError("amplifier: need supply_v > 0 and diode_drop_v >= 0")

    @property
    def freewheel_clamp_v(self) -> float:
        """Terminal voltage with the bridge off and a current flowing: the supply plus the two
        diodes the current returns through."""
        return self.supply_v + 2.0 * self.diode_drop_v


def load_amplifier_params(path: Path | None = None) -> AmplifierParams:
    """The table [amplifier] of motors.toml (the shipped file unless `path` is given)."""
    if path is None:
        text = resources.files("canbench.plant.config").joinpath(MOTORS_TOML).read_text()
    else:
        text = Path(path).read_text()
    table = tomllib.loads(text).get("amplifier")
    if table is None:
        raise MotorConfigError(f"{MOTORS_TOML}: missing table [amplifier]")
    try:
        return AmplifierParams(**table)
    except TypeError as exc:
        raise MotorConfigError(f"amplifier: {exc}") from None
