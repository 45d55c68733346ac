"""Firmware's `round_half_even`, the plant's (`canbench.plant.rounding`) through the runtime,
firmware's one seam to the world."""

from canbench.plant.rounding import round_half_even

__all__ = ["round_half_even"]
