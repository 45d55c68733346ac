"""A single-turn potentiometer as its wiper pin sees it.

The shaft angle psi in [0, 2 pi) (wrapped) maps linearly onto the resistive track, which covers
the electrical travel centred on the turn; the rest of the turn is the dead band at the wrap
where the wiper touches no track and floats:

    psi_0 = (2 pi - travel) / 2                       start of the track
    V = V_supply * (psi - psi_0) / travel + offset + noise,   psi_0 <= psi <= psi_0 + travel
    V = floating_v + noise                                    in the dead band

clamped to [0, V_supply]. Increasing shaft angle raises the wiper voltage.

Faults (`canbench.plant.faultable.Faultable`): `inject_fault("open")` makes the wiper float
(reads `floating_v` plus noise everywhere); `inject_fault("noisy", sigma_v=...)` adds noise;
`remove_fault(kind)` restores normal operation.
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

TWO_PI: Final = 2.0 * math.pi


class PotFault(enum.Enum):
    OPEN_CIRCUIT = "open_circuit"
    EXTRA_NOISE = "extra_noise"


#: The fault modes the pot takes, by their `--fault` name.
FAULT_MODES: Final = {"open": PotFault.OPEN_CIRCUIT, "noisy": PotFault.EXTRA_NOISE}
#: Extra noise of a "noisy" pot when no sigma_v is given (assumed: a worn track).
DEFAULT_NOISE_SIGMA_V: Final = 0.05


@dataclass(frozen=True)
class PotentiometerParams:
    supply_v: float
    electrical_travel_rad: float
    offset_v: float
    noise_sigma_v: float
    floating_v: float  # what a floating wiper reads: ~0 V with a pull-down, supply_v with a pull-up

    def __post_init__(self) -> None:
        if not 0.0 < self.electrical_travel_rad < TWO_PI:
            raise ValueError("potentiometer electrical travel must be in (0, 2 pi) rad")
        if self.supply_v <= 0.0 or self.noise_sigma_v < 0.0:
            raise ValueError("potentiometer needs supply_v > 0 and noise_sigma_v >= 0")

    @property
    def track_start_rad(self) -> float:
        return 0.5 * (TWO_PI - self.electrical_travel_rad)

    def ideal_voltage_v(self, shaft_angle_rad: float) -> float | None:
        """Noise-free wiper voltage, None in the dead band (no track under the wiper)."""
        psi = shaft_angle_rad % TWO_PI - self.track_start_rad
        if psi < 0.0 or psi > self.electrical_travel_rad:
            return None
        return self.supply_v * psi / self.electrical_travel_rad + self.offset_v


class Potentiometer:
    """Wiper voltage of a single-turn pot; the plant sets the shaft angle every step."""

    def __init__(self, params: PotentiometerParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = NormalStream(rng)
        self.shaft_angle_rad = 0.0
        self.fault: PotFault | None = None
        self._extra_sigma_v = 0.0

    def set_shaft_angle(self, shaft_angle_rad: float) -> None:
        self.shaft_angle_rad = shaft_angle_rad

    def wiper_voltage_v(self) -> float:
        """One sample of the wiper pin (volts, with noise drawn per call)."""
        p = self.params
        ideal = (
            None if self.fault is PotFault.OPEN_CIRCUIT else p.ideal_voltage_v(self.shaft_angle_rad)
        )
        volts = p.floating_v if ideal is None else ideal
        sigma = math.hypot(p.noise_sigma_v, self._extra_sigma_v)
        if sigma > 0.0:
            volts += sigma * self._noise.draw()
        return min(p.supply_v, max(0.0, volts))

    # -- faults (the Faultable interface) --------------------------------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in FAULT_MODES:
            raise ValueError(refusal(tuple(FAULT_MODES), kind, "modes"))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """open: the wiper floats; noisy: add `sigma_v` RMS noise."""
        self.check_fault(kind)
        fault = FAULT_MODES[kind]
        self.fault = fault
        noisy = fault is PotFault.EXTRA_NOISE
        self._extra_sigma_v = float(options.get("sigma_v", DEFAULT_NOISE_SIGMA_V)) if noisy else 0.0
        return f"pot {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """The pot's fault ends, whatever its kind (it carries one at a time)."""
        self.fault = None
        self._extra_sigma_v = 0.0
        return "pot clear"
