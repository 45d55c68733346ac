"""Quadrature encoder on a wheel module's output shaft: an unbounded signed count."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass

from canbench.plant.config_file import require_positive


@dataclass(frozen=True)
class EncoderParams:
    counts_per_rev: int

    def __post_init__(self) -> None:
        require_positive("encoder", counts_per_rev=self.counts_per_rev)


class Encoder:
    """count = floor(angle * counts_per_rev / (2 pi)); the firmware differentiates for speed."""

    def __init__(self, params: EncoderParams) -> None:
        self.params = params

    def count(self, angle_rad: float) -> int:
        return math.floor(angle_rad * self.params.counts_per_rev / (2.0 * math.pi))
