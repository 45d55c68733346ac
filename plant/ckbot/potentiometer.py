"""The module's joint potentiometer: a voltage linear in joint angle, with noise and faults."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Final

import numpy as np

from canbench.plant.config_file import ConfigError
from canbench.plant.faultable import FaultOption, refusal


class PotFault(enum.Enum):
    """The pot's fault state."""

    NONE = "none"
    OPEN_CIRCUIT = "open_circuit"  # wiper lifted: the ADC pull-down reads open_circuit_v
    NOISY = "noisy"  # worn track: noise std rises to fault_noise_std_v


#: The fault modes the pot takes, by their `--fault` name.
FAULT_MODES: Final = {"open": PotFault.OPEN_CIRCUIT, "noisy": PotFault.NOISY}


@dataclass(frozen=True)
class PotentiometerParams:
    angle_min_rad: float
    angle_max_rad: float
    volts_at_min_v: float
    volts_at_max_v: float
    noise_std_v: float
    fault_noise_std_v: float
    open_circuit_v: float

    def __post_init__(self) -> None:
        if not self.angle_max_rad > self.angle_min_rad:
            raise ConfigError("potentiometer angle_max_rad must exceed angle_min_rad")
        if self.noise_std_v < 0.0 or self.fault_noise_std_v < 0.0:
            raise ConfigError("potentiometer noise std must be >= 0")

    @property
    def volts_per_rad(self) -> float:
        span_v = self.volts_at_max_v - self.volts_at_min_v
        return span_v / (self.angle_max_rad - self.angle_min_rad)

    def ideal_voltage_v(self, angle_rad: float) -> float:
        """v = v_min + (angle - angle_min) * (v_max - v_min) / (angle_max - angle_min)."""
        return self.volts_at_min_v + (angle_rad - self.angle_min_rad) * self.volts_per_rad

    def angle_rad(self, voltage_v: float) -> float:
        """The inverse map, for firmware-side tests and benches: volts to joint angle."""
        return self.angle_min_rad + (voltage_v - self.volts_at_min_v) / self.volts_per_rad


class Potentiometer:
    """Samples the voltage for a joint angle; each sample draws fresh noise from `rng`."""

    def __init__(self, params: PotentiometerParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self.fault = PotFault.NONE

    # -- faults (the `canbench.plant.faultable.Faultable` interface) ------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if "sigma_v" in options:
            raise ValueError("takes no sigma= (its noisy level is its fault_noise_std_v parameter)")
        if kind not in FAULT_MODES:
            raise ValueError(refusal(tuple(FAULT_MODES), kind, "modes"))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """open: the wiper lifts; noisy: the noise rises to `fault_noise_std_v`."""
        self.check_fault(kind, **options)
        self.fault = FAULT_MODES[kind]
        return f"pot {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        self.fault = PotFault.NONE
        return "pot clear"

    def sample_v(self, angle_rad: float) -> float:
        if self.fault is PotFault.OPEN_CIRCUIT:
            return self.params.open_circuit_v
        std_v = self.params.noise_std_v
        if self.fault is PotFault.NOISY:
            std_v = self.params.fault_noise_std_v
        noise_v = float(self._rng.normal(0.0, std_v)) if std_v > 0.0 else 0.0
        return self.params.ideal_voltage_v(angle_rad) + noise_v
