"""The firmware's rounding is Python's round() of a float, value for value."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canbench.firmware.runtime.rounding import round_half_even


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_it_agrees_with_round_on_every_finite_float(x):
    assert round_half_even(x) == round(x)


@pytest.mark.parametrize(
    "x",
    [
        0.5,
        1.5,
        2.5,
        -0.5,
        -1.5,
        -2.5,
        0.49999999999999994,
        -0.49999999999999994,
        2.0**52 + 1,
        -(2.0**53),
        4095.5,
        4094.5,
        1e300,
        -1e-300,
        -0.0,
    ],
)
def test_ties_go_to_even_and_the_edges_hold(x):
    assert round_half_even(x) == round(x)
    assert type(round_half_even(x)) is int


@pytest.mark.parametrize("x", [math.nan, math.inf, -math.inf])
def test_nan_and_infinities_raise_as_round_does(x):
    with pytest.raises((ValueError, OverflowError)) as expected:
        round(x)
    with pytest.raises(expected.type):
        round_half_even(x)
