"""Standard-normal samples of one sensor's seeded stream, drawn from numpy in blocks.

A numpy call per sample costs about a microsecond, and the gripper's current sensors are sampled
6000 times per simulated second. `Generator.standard_normal(n)` yields exactly the values of n
successive `standard_normal()` calls, so drawing a block and handing it out one value at a time
gives every sensor the same noise, sample for sample, as drawing each on demand. The stream must
be the sensor's own (as `kernel.rng(name)` or a spawned child gives it): a block draws ahead.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

import numpy as np

BLOCK_SAMPLES: Final = 1024


class NormalStream:
    """`draw()` returns the next standard-normal sample of `rng`."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._block: list[float] = []  # the next samples, last one first (list.pop is O(1))

    def draw(self) -> float:
        block = self._block
        if not block:
            block = self._block = self._rng.standard_normal(BLOCK_SAMPLES).tolist()
            block.reverse()
        return block.pop()
