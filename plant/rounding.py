"""`round(x)` of a float, to the nearest int with ties to even, as compiled code computes it.

mypyc calls `round` through the builtins module (about 700 instructions a call), but computes
`math.floor` of a float inline. The kernel (seconds to nanoseconds) and the firmware's ADC, PWM
and fixed-point conversions round about 16 000 times per simulated second of the gripper bench.
`x - floor(x)` is exact for every finite double, so this agrees with `round` everywhere, NaN and
infinities included (they raise as `round` does); hil_tests/test_rounding.py checks it.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math


def round_half_even(x: float) -> int:
    floor = math.floor(x)
    rest = x - floor
    if rest > 0.5 or (rest == 0.5 and floor & 1):
        return floor + 1
    return floor
