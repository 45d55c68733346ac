"""The module's joint potentiometer: a voltage linear in joint angle, with noise and faults."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from canbench.plant.config_file import ConfigError


class PotFault(enum.Enum):
    """Fault hooks a test can switch on."""

    NONE = "none"
    OPEN_CIRCUIT = "open_circuit"  # wiper lifted: the ADC pull-down reads open_circuit_v
    NOISY = "noisy"  # worn track: noise std rises to fault_noise_std_v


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

    def set_fault(self, fault: PotFault) -> None:
        self.fault = PotFault(fault)

    def sample_v(self, angle_rad: float) -> float:
        if self.fault is PotFault.OPEN_CIRCUIT:
            return self.params.open_circuit_v
        std_v = self.params.noise_std_v
        if self.fault is PotFault.NOISY:
            std_v = self.params.fault_noise_std_v
        noise_v = float(self._rng.normal(0.0, std_v)) if std_v > 0.0 else 0.0
        return self.params.ideal_voltage_v(angle_rad) + noise_v
