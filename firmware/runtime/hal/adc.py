"""An ADC channel: samples a pin's voltage and quantises it, clipping at the reference."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable

from canbench.firmware.runtime.rounding import round_half_even


class AdcChannel:
    """`source` is the pin: a callable returning the voltage the plant puts on it."""

    def __init__(self, source: Callable[[], float], *, vref_v: float = 3.3, bits: int = 12) -> None:
        if not vref_v > 0:
            raise ValueError(f"ADC reference must be positive, got {vref_v} V")
        if not 1 <= bits <= 24:
            raise ValueError(f"ADC resolution must be 1..24 bits, got {bits}")
        self.source = source
        self.vref_v = vref_v
        self.bits = bits
        self.full_scale = (1 << bits) - 1

    def read_counts(self) -> int:
        # counts = round(clip(v, 0, vref) / vref * (2^bits - 1))   (the clip as comparisons:
        # the fast loops sample an ADC 7000 times per simulated second)
        volts = self.source()
        vref = self.vref_v
        if volts < 0.0:
            volts = 0.0
        elif volts > vref:
            volts = vref
        return round_half_even(volts / vref * self.full_scale)

    def counts_to_volts(self, counts: int) -> float:
        return counts * self.vref_v / self.full_scale

    def read_volts(self) -> float:
        """The quantised voltage, as firmware would compute it from the counts."""
        return self.counts_to_volts(self.read_counts())

    def reset(self) -> None:
        """An ADC keeps no state across a reset."""
