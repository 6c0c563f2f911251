"""q-feel schedules (loader_rt.feel.schedule): interpolation against numpy's own
``interp``, clamping, the range the stability guard must check, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.errors import ConfigError
from loader_rt.feel.schedule import (
    evaluate,
    gradient_range,
    make_schedule,
    schedule_points,
)

Q = (5_000.0, 15_000.0, 30_000.0)
K = (900.0, 1751.26, 2600.0)


def _schedule():
    return make_schedule("dynamic_pressure_pa", Q, K, breakout_n=(2.0, 4.0, 6.0),
                         damping_n_s_per_m=(10.0, 20.0, 15.0))


@pytest.mark.parametrize("q", [0.0, 5_000.0, 9_000.0, 15_000.0, 22_500.0, 30_000.0, 1e6],
                         ids=lambda q: f"q={q:g}")
def test_interpolates_like_numpy_and_clamps(q: float) -> None:
    feel = evaluate(_schedule(), q)
    assert feel.gradient_n_per_m == pytest.approx(np.interp(q, Q, K), rel=1e-12)
    assert feel.breakout_n == pytest.approx(np.interp(q, Q, (2.0, 4.0, 6.0)), rel=1e-12)
    assert feel.damping_n_s_per_m == pytest.approx(np.interp(q, Q, (10.0, 20.0, 15.0)), rel=1e-12)


def test_optional_columns_stay_none() -> None:
    feel = evaluate(make_schedule("calibrated_airspeed_m_per_s", (50.0, 200.0), (1000.0, 2000.0)),
                    125.0)
    assert feel.gradient_n_per_m == pytest.approx(1500.0)
    assert feel.breakout_n is None and feel.damping_n_s_per_m is None


def test_non_finite_condition_gives_the_first_row_not_nan() -> None:
    assert evaluate(_schedule(), math.nan).gradient_n_per_m == K[0]


def test_range_and_points() -> None:
    s = make_schedule("dynamic_pressure_pa", Q, (1200.0, 800.0, 2600.0))
    assert gradient_range(s) == (800.0, 2600.0)
    assert [p.gradient_n_per_m for p in schedule_points(s)] == [1200.0, 800.0, 2600.0]


@given(st.lists(st.floats(0, 5e4), min_size=2, max_size=8, unique=True),
       st.data())
def test_every_produced_gradient_is_inside_the_range(xs: list[float], data: st.DataObject) -> None:
    xs = sorted(xs)
    ks = data.draw(st.lists(st.floats(0, 1e5), min_size=len(xs), max_size=len(xs)))
    s = make_schedule("dynamic_pressure_pa", tuple(xs), tuple(ks))
    lo, hi = gradient_range(s)
    q = data.draw(st.floats(-1e5, 1e6))
    k = evaluate(s, q).gradient_n_per_m
    assert lo - 1e-9 * hi <= k <= hi + 1e-9 * hi


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"variable": "mach"}, "over"),
    ({"at": (1.0,), "gradient_n_per_m": (1.0,)}, "at"),
    ({"at": (2.0, 1.0)}, "at"),
    ({"at": (-1.0, 1.0)}, "at"),
    ({"gradient_n_per_m": (1.0, 2.0, 3.0)}, "gradient_n_per_m"),
    ({"gradient_n_per_m": (1.0, -2.0)}, "gradient_n_per_m"),
    ({"gradient_n_per_m": (1.0, math.nan)}, "gradient_n_per_m"),
], ids=["variable", "one-point", "decreasing", "negative-q", "length", "negative-k", "nan-k"])
def test_bad_schedules_name_the_key(kwargs: dict, needle: str) -> None:
    args = {"variable": "dynamic_pressure_pa", "at": (1.0, 2.0), "gradient_n_per_m": (1.0, 2.0)}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=needle) as info:
        make_schedule(args["variable"], args["at"], args["gradient_n_per_m"], where="s")
    assert "\n" not in str(info.value)
