"""Actuator outputs: an H-bridge PWM (duty to volts) and a DAC (code to volts).

The sink is the pin seen from the plant: a callable that takes the volts the output drives. On
reset both outputs return to zero volts, the state a motor driver's enable pull-down gives.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable

from canbench.firmware.runtime.rounding import round_half_even


class PwmOutput:
    def __init__(self, sink: Callable[[float], None], *, supply_v: float, resolution: int = 1000):
        if not supply_v > 0:
            raise ValueError(f"PWM supply must be positive, got {supply_v} V")
        self.sink = sink
        self.supply_v = supply_v
        self.resolution = resolution
        self.duty = 0.0
        self.reset()

    def set_duty(self, duty: float) -> None:
        """Signed duty in [-1, 1] (sign = bridge direction), quantised to the timer resolution."""
        if duty < -1.0:
            duty = -1.0
        elif duty > 1.0:
            duty = 1.0
        resolution = self.resolution
        self.duty = duty = round_half_even(duty * resolution) / resolution
        self.sink(duty * self.supply_v)

    def set_volts(self, volts: float) -> None:
        """The duty that gives `volts` from the supply (what a current loop computes)."""
        self.set_duty(volts / self.supply_v)

    def reset(self) -> None:
        self.duty = 0.0
        self.sink(0.0)


class DacOutput:
    def __init__(
        self, sink: Callable[[float], None], *, vmin_v: float, vmax_v: float, bits: int = 12
    ) -> None:
        if not vmax_v > vmin_v:
            raise ValueError(f"DAC range [{vmin_v}, {vmax_v}] V is empty")
        self.sink = sink
        self.vmin_v = vmin_v
        self.vmax_v = vmax_v
        self.full_scale = (1 << bits) - 1
        self.code = 0
        self.reset()

    def write_volts(self, volts: float) -> None:
        span = self.vmax_v - self.vmin_v
        fraction = min(max((volts - self.vmin_v) / span, 0.0), 1.0)
        self.code = round_half_even(fraction * self.full_scale)
        self.sink(self.vmin_v + self.code * span / self.full_scale)

    def reset(self) -> None:
        # the zero-volt code (or the nearest the range allows)
        self.write_volts(min(max(0.0, self.vmin_v), self.vmax_v))
