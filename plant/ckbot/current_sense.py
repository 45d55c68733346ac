"""Motor current sense: a bidirectional shunt amplifier read by the module's ADC."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canbench.plant.config_file import ConfigError


@dataclass(frozen=True)
class CurrentSenseParams:
    gain_v_a: float
    offset_v: float
    rail_max_v: float
    noise_std_v: float

    def __post_init__(self) -> None:
        if not self.gain_v_a > 0.0 or not self.rail_max_v > 0.0 or self.noise_std_v < 0.0:
            raise ConfigError("current sense gain and rail must be > 0, noise >= 0")

    def current_a(self, voltage_v: float) -> float:
        """The inverse map for firmware: i = (v - offset) / gain."""
        return (voltage_v - self.offset_v) / self.gain_v_a


class CurrentSense:
    """v = clip(offset + gain * i + noise, 0, rail)."""

    def __init__(self, params: CurrentSenseParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng

    def sample_v(self, current_a: float) -> float:
        p = self.params
        noise_v = float(self._rng.normal(0.0, p.noise_std_v)) if p.noise_std_v > 0.0 else 0.0
        return min(max(p.offset_v + p.gain_v_a * current_a + noise_v, 0.0), p.rail_max_v)
