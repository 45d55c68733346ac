"""The lead between a sensor and a HAL pin, for sensors without fault hooks of their own.

A bench declares `AdcLead(pin, rng)` or `DecoderLead(pin, rng)` as a sensor target; a fault
rewires the pin's source as a cut or shorted lead would, and removing it restores the source.
Both implement `canbench.plant.faultable.Faultable`. ADC pins: open (reads OPEN_PIN_V), noisy
(adds seeded Gaussian noise), stuck (holds a value, default the present one), saturated (a
rail: the ADC reference or 0 V). Decoder pins: disconnect (edges stop), missing-edges (a
seeded binomial share of the edges is lost for good).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.plant.faultable import FaultOption, refusal

#: What a pin reads with the wire to its sensor cut: a pull-down takes it to 0 V (assumed).
OPEN_PIN_V = 0.0
#: Noise picked up by a "noisy" lead when no sigma_v is given (assumed).
DEFAULT_NOISE_SIGMA_V = 0.05
#: Share of edges lost on a "missing-edges" lead when no fraction is given (assumed).
DEFAULT_MISSING_FRACTION = 0.1
ADC_MODES = ("open", "noisy", "stuck", "saturated")
DECODER_MODES = ("disconnect", "missing-edges")


class AdcLead:
    """The lead to an ADC input."""

    def __init__(self, pin: AdcChannel, rng: np.random.Generator) -> None:
        self.pin = pin
        self.rng = rng
        self.original = pin.source

    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in ADC_MODES:
            raise ValueError(refusal(ADC_MODES, kind, "modes"))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        self.check_fault(kind)
        self.pin.source = self._rewired(kind, options)
        return f"pin {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        self.pin.source = self.original
        return "pin clear"

    def _rewired(self, kind: str, options: dict[str, FaultOption]) -> Callable[[], float]:
        source = self.original
        if kind == "open":
            return lambda: OPEN_PIN_V
        if kind == "noisy":
            sigma_v = float(options.get("sigma_v", DEFAULT_NOISE_SIGMA_V))
            return lambda: source() + sigma_v * float(self.rng.standard_normal())
        if kind == "stuck":
            held = float(options["value_v"]) if "value_v" in options else source()
            return lambda: held
        rail = self.pin.vref_v if options.get("rail", "high") == "high" else 0.0
        return lambda: rail


class DecoderLead:
    """The A/B leads to a quadrature decoder: edges lost while faulted stay lost."""

    def __init__(self, pin: QuadratureDecoder, rng: np.random.Generator) -> None:
        self.pin = pin
        self.rng = rng
        self.original = pin.edge_source
        self.lost_edges = 0

    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in DECODER_MODES:
            raise ValueError(refusal(DECODER_MODES, kind, "modes"))

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        self.check_fault(kind)
        if kind == "disconnect":
            frozen = self.original() - self.lost_edges
            self.pin.edge_source = lambda: frozen
        else:
            fraction = float(options.get("fraction", DEFAULT_MISSING_FRACTION))
            self.pin.edge_source = self._losing(fraction)
        return f"pin {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """The count resumes from the pins' present state: missed edges stay missed."""
        source = self.original
        self.lost_edges = source() - self.pin.edge_source()
        offset = self.lost_edges
        self.pin.edge_source = lambda: source() - offset
        return "pin clear"

    def _losing(self, fraction: float) -> Callable[[], int]:
        source = self.original
        state = {"last": source(), "lost": self.lost_edges}

        def edges() -> int:
            now = source()
            delta = now - state["last"]
            state["last"] = now
            if delta:
                lost = int(self.rng.binomial(abs(delta), fraction))
                state["lost"] += lost if delta > 0 else -lost
            self.lost_edges = state["lost"]
            return now - state["lost"]

        return edges
