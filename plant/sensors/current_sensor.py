"""A current-to-voltage sensor (the servo amplifier's voltage follower) as its output pin sees it.

    V = offset_v + gain_v_per_a * i + noise,   clamped to [0, supply_v] (the rails)

The offset sits at mid-rail so both current directions are measurable; currents beyond
(supply_v - offset_v) / gain saturate at a rail.

Faults (`canbench.plant.faultable.Faultable`): `inject_fault("stuck", value_v=...)` freezes the
output at a value; `inject_fault("saturated", rail="high")` pins it to a rail;
`remove_fault(kind)`.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from canbench.plant.faultable import FaultOption, refusal
from canbench.plant.sensors.noise import NormalStream


class CurrentSensorFault(enum.Enum):
    STUCK = "stuck"
    SATURATED = "saturated"


#: The fault modes the sensor takes, by their `--fault` name.
FAULT_MODES: Final = {"stuck": CurrentSensorFault.STUCK, "saturated": CurrentSensorFault.SATURATED}


@dataclass(frozen=True)
class CurrentSensorParams:
    supply_v: float
    gain_v_per_a: float
    offset_v: float
    noise_sigma_v: float

    def __post_init__(self) -> None:
        if self.supply_v <= 0.0 or self.gain_v_per_a == 0.0 or self.noise_sigma_v < 0.0:
            raise ValueError("current sensor needs supply_v > 0, gain != 0, noise_sigma_v >= 0")

    def current_from_voltage_a(self, volts: float) -> float:
        """Inverse of the ideal transfer (what a calibrated firmware computes)."""
        return (volts - self.offset_v) / self.gain_v_per_a


class CurrentSensor:
    """Output voltage for the motor current the plant sets every step."""

    def __init__(self, params: CurrentSensorParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = NormalStream(rng)
        self.current_a = 0.0
        self.fault: CurrentSensorFault | None = None
        self._fault_value_v = 0.0

    def set_current(self, current_a: float) -> None:
        self.current_a = current_a

    def output_voltage_v(self) -> float:
        """One sample of the output pin (volts, with noise drawn per call)."""
        p = self.params
        if self.fault is not None:
            return self._fault_value_v
        volts = p.offset_v + p.gain_v_per_a * self.current_a
        if p.noise_sigma_v > 0.0:
            volts += p.noise_sigma_v * self._noise.draw()
        # clamp to the rails (comparisons, not min/max: this runs for every sample)
        if volts > 0.0:
            return volts if volts < p.supply_v else p.supply_v
        return 0.0

    # -- faults (the Faultable interface) --------------------------------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in FAULT_MODES:
            raise ValueError(refusal(tuple(FAULT_MODES), kind, "modes"))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """stuck: output frozen at `value_v` (default: the present noise-free reading);
        saturated: output pinned at the `rail` ("high", the default, or "low")."""
        self.check_fault(kind)
        fault = FAULT_MODES[kind]
        p = self.params
        if fault is CurrentSensorFault.STUCK:
            value_v = float(options.get("value_v", math.nan))
            if math.isnan(value_v):
                value_v = p.offset_v + p.gain_v_per_a * self.current_a
            self._fault_value_v = min(p.supply_v, max(0.0, value_v))
        else:
            self._fault_value_v = p.supply_v if options.get("rail", "high") == "high" else 0.0
        self.fault = fault
        return f"current sensor {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        self.fault = None
        return "current sensor clear"
