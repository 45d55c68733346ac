"""Parameters of a brushed DC torque motor, loaded from `plant/config/motors.toml`."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Final

from canbench.plant.config_file import PLANT_PARAMETERS, ConfigError, ConfigFile

MOTORS_TOML: Final = "motors.toml"


class MotorConfigError(ConfigError):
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
    config = ConfigFile.read(PLANT_PARAMETERS, MOTORS_TOML, path, MotorConfigError)
    if not config.has(name):
        raise config.error(name, f"no such motor; have {sorted(config.tables)}")
    table = config.table(name)
    table.pop("model", None)
    return config.build(DcMotorParams, name, table, name=name)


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
    config = ConfigFile.read(PLANT_PARAMETERS, MOTORS_TOML, path, MotorConfigError)
    return config.build(AmplifierParams, "amplifier")
