"""The transition rule (``loader_rt.transition``): closed forms of the bounds it promises."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.transition import (
    SMOOTHSTEP_PEAK_SLOPE,
    ramp_step_n,
    smoothstep_s,
    transition_rate_n_per_s,
)


def test_rate_is_the_smaller_of_the_force_rate_and_the_centre_speed_times_k() -> None:
    assert transition_rate_n_per_s(1751.26, 150.0, 0.1) == pytest.approx(150.0)
    assert transition_rate_n_per_s(300.0, 150.0, 0.1) == pytest.approx(30.0)
    assert transition_rate_n_per_s(0.0, 150.0, 0.1) == 150.0  # a force law: no centre
    assert transition_rate_n_per_s(math.inf, 150.0, 0.1) == 150.0
    # a spring too soft to hold the stick: the floor, never 0 (a denormal K underflows)
    assert transition_rate_n_per_s(0.05, 150.0, 0.1) == pytest.approx(15.0)
    assert transition_rate_n_per_s(5e-324, 150.0, 0.1) == pytest.approx(15.0)


def test_smoothstep_duration_keeps_the_steepest_slope_within_the_rate() -> None:
    d = smoothstep_s(100.0, 50.0, 0.2)
    assert d == pytest.approx(3.0)
    # the numerical steepest slope of the smoothstep of 100 N over d
    u = [i / 10_000 for i in range(10_001)]
    f = [100.0 * (3 * x * x - 2 * x ** 3) for x in u]
    slope = max(abs(b - a) / (d / 10_000) for a, b in itertools.pairwise(f))
    assert slope == pytest.approx(50.0, rel=1e-3)
    assert SMOOTHSTEP_PEAK_SLOPE * 100.0 / d == pytest.approx(50.0)
    assert smoothstep_s(0.1, 50.0, 0.2) == 0.2
    assert smoothstep_s(math.nan, 50.0, 0.2) == 0.2


@given(st.floats(-1e4, 1e4), st.floats(0.0, 1e4), st.floats(0.0, 1.0))
def test_ramp_moves_towards_zero_by_at_most_rate_dt(offset: float, rate: float,
                                                    dt: float) -> None:
    out = ramp_step_n(offset, rate, dt)
    assert abs(out) <= abs(offset)
    assert abs(offset - out) <= rate * dt + 1e-9
    assert out == 0.0 or math.copysign(1.0, out) == math.copysign(1.0, offset)
    if abs(offset) > rate * dt:
        assert abs(offset - out) == pytest.approx(rate * dt)
