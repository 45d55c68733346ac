"""An optical quadrature encoder as its A/B pins see it.

The shaft angle theta gives the signed edge index (one edge per quarter line, x4):

    n = floor(theta / (2 pi) * 4 * lines)

and the A/B levels are the Gray code of n: n mod 4 = 0, 1, 2, 3 -> (A, B) = (0,0), (0,1), (1,1),
(1,0). So when n counts up, B leads A; when n counts down, A leads B. After N revolutions in the
positive direction the index has advanced by 4 * lines * N.

Faults (`canbench.plant.faultable.Faultable`): `inject_fault("disconnect")` freezes A/B (no
more edges); `inject_fault("missing-edges", fraction=...)` drops that fraction of edges (seeded
binomial draw per update, the reported index lags the shaft by the lost edges);
`remove_fault(kind)`. Lost edges stay lost, as in hardware.

Counting the edges is the firmware's x4 decoder peripheral
(`canbench.firmware.runtime.hal.qdec.QuadratureDecoder`), which misses edges above its rate.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from canbench.plant.faultable import FaultOption, refusal

TWO_PI: Final = 2.0 * math.pi
GRAY_AB: Final[tuple[tuple[int, int], ...]] = ((0, 0), (0, 1), (1, 1), (1, 0))


class EncoderFault(enum.Enum):
    DISCONNECTED = "disconnected"
    MISSING_EDGES = "missing_edges"


#: The fault modes the encoder takes, by their `--fault` name.
FAULT_MODES: Final = {
    "disconnect": EncoderFault.DISCONNECTED,
    "missing-edges": EncoderFault.MISSING_EDGES,
}
#: Share of edges lost by "missing-edges" when no fraction is given (assumed).
DEFAULT_MISSING_FRACTION: Final = 0.1


@dataclass(frozen=True)
class EncoderParams:
    lines_per_rev: int

    def __post_init__(self) -> None:
        if not isinstance(self.lines_per_rev, int) or self.lines_per_rev <= 0:
            raise ValueError("encoder lines_per_rev must be a positive integer")

    @property
    def edges_per_rev(self) -> int:
        return 4 * self.lines_per_rev

    def edge_index_of(self, shaft_angle_rad: float) -> int:
        """n = floor(theta / (2 pi) * 4 * lines)."""
        return math.floor(shaft_angle_rad / TWO_PI * self.edges_per_rev)


class QuadratureEncoder:
    """A/B output of one encoder; the plant sets the shaft angle every step."""

    def __init__(self, params: EncoderParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._true_index = 0
        self._lost_edges = 0  # edges the A/B pins never showed (MISSING_EDGES)
        self._frozen_index = 0
        self.fault: EncoderFault | None = None
        self._missing_fraction = 0.0

    def set_shaft_angle(self, shaft_angle_rad: float) -> None:
        index = self.params.edge_index_of(shaft_angle_rad)
        delta = index - self._true_index
        self._true_index = index
        if delta and self.fault is EncoderFault.MISSING_EDGES:
            lost = int(self._rng.binomial(abs(delta), self._missing_fraction))
            self._lost_edges += lost if delta > 0 else -lost

    def edge_index(self) -> int:
        """The signed edge index the A/B pins currently encode."""
        if self.fault is EncoderFault.DISCONNECTED:
            return self._frozen_index
        return self._true_index - self._lost_edges

    def ab_levels(self) -> tuple[int, int]:
        """(A, B) pin levels, 0 or 1."""
        return GRAY_AB[self.edge_index() % 4]

    # -- faults (the Faultable interface) --------------------------------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in FAULT_MODES:
            raise ValueError(refusal(tuple(FAULT_MODES), kind, "modes"))
        fraction = float(options.get("fraction", DEFAULT_MISSING_FRACTION))
        if not 0.0 <= fraction <= 1.0:
            raise ValueError("missing-edge fraction must be in [0, 1]")

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """disconnect: A/B stuck at their present levels; missing-edges: drop `fraction`."""
        self.check_fault(kind, **options)
        fault = FAULT_MODES[kind]
        self._frozen_index = self.edge_index()
        self.fault = fault
        missing = fault is EncoderFault.MISSING_EDGES
        fraction = float(options.get("fraction", DEFAULT_MISSING_FRACTION))
        self._missing_fraction = fraction if missing else 0.0
        return f"encoder {kind}"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """Reconnect: the pins show the shaft again; edges lost meanwhile stay lost."""
        if self.fault is EncoderFault.DISCONNECTED:
            self._lost_edges = self._true_index - self._frozen_index
        self.fault = None
        self._missing_fraction = 0.0
        return "encoder clear"
