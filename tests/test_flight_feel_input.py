"""flight_feel: the q-feel schedule, the bob weight and the link's fade combined
for one axis, and the run summary's aircraft block."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.feel.schedule import make_schedule
from loader_rt.flight.bobweight import initial_bob_state
from loader_rt.flight.config import BobWeightMode
from loader_rt.flight.feel_input import StaticFeel, flight_feel
from loader_rt.flight.model import FlightState
from loader_rt.flight.summary import aircraft_block

STATIC = StaticFeel(gradient_n_per_m=1751.26, breakout_n=3.0, damping_n_s_per_m=0.0,
                    bob_weight_n_per_g=44.48)
Q, K = (6_000.0, 14_279.0, 25_000.0), (900.0, 1751.26, 2400.0)
SCHED = make_schedule("dynamic_pressure_pa", Q, K, breakout_n=(2.0, 3.0, 5.0))


def state(q: float = 14_279.0, n_z: float = 1.0, blend: float = 1.0) -> FlightState:
    return FlightState(time_s=0.0, n_z_g=n_z, dynamic_pressure_pa=q,
                       calibrated_airspeed_m_per_s=150.0, pitch_trim_norm=-0.1,
                       on_ground=False, feel_blend=blend)


@given(st.floats(0, 40_000), st.floats(-1, 6), st.floats(0, 1))
def test_blends_scheduled_and_static_feel(q: float, n_z: float, b: float) -> None:
    mem = initial_bob_state(1.0)
    _, f = flight_feel(STATIC, SCHED, state(q, n_z, b), mem, mode=BobWeightMode.MANOEUVRE,
                       period_s=1 / 64)
    k_sched = float(np.interp(q, Q, K))
    assert f.gradient_n_per_m == pytest.approx(STATIC.gradient_n_per_m
                                               + b * (k_sched - STATIC.gradient_n_per_m))
    assert f.breakout_n == pytest.approx(3.0 + b * (float(np.interp(q, Q, (2.0, 3.0, 5.0))) - 3.0))
    assert f.damping_n_s_per_m == 0.0  # the schedule has no damping column: static stands
    assert f.bob_n == pytest.approx(b * 44.48 * (n_z - 1.0), abs=1e-9)


def test_faded_out_is_exactly_the_static_feel() -> None:
    _, f = flight_feel(STATIC, SCHED, state(25_000.0, 3.0, 0.0), initial_bob_state(1.0),
                       mode=BobWeightMode.TOTAL, period_s=0.01)
    assert (f.gradient_n_per_m, f.breakout_n, f.bob_n) == (1751.26, 3.0, 0.0)


def test_no_schedule_keeps_the_profile_values_and_a_bad_blend_is_static() -> None:
    _, f = flight_feel(STATIC, None, state(25_000.0, 2.0), initial_bob_state(1.0),
                       mode=BobWeightMode.TOTAL, period_s=0.01)
    assert f.gradient_n_per_m == 1751.26 and f.bob_n == pytest.approx(44.48)
    _, f = flight_feel(STATIC, SCHED, state(25_000.0, 2.0, math.nan), initial_bob_state(1.0),
                       mode=BobWeightMode.TOTAL, period_s=0.01)
    assert f.blend == 0.0 and f.gradient_n_per_m == 1751.26


def test_aircraft_block() -> None:
    n = 100
    nz = [1.0] * 20 + [1.0 + 0.5 * min(1.0, k / 20) for k in range(n - 20)]
    force = [0.0] * 20 + [45.0 * min(1.0, k / 20) for k in range(n - 20)]
    block = aircraft_block(aircraft="T38", altitude_ft=10_000, airspeed_kts=300,
                           trim_n_z_g=1.0, pitch_trim_norm=-0.115, n_z_g=nz,
                           stick_force_n=force, frame_cost_us={"p50": 35.0})
    assert block["model"] == "T38" and block["n_z_peak_g"] == 1.5
    assert block["stick_force_per_g_n"] == pytest.approx(90.0)
    assert block["frame_cost_us"] == {"p50": 35.0}
    flat = aircraft_block(aircraft="T38", altitude_ft=0, airspeed_kts=300, trim_n_z_g=1.0,
                          pitch_trim_norm=0.0, n_z_g=[1.0, 1.0], stick_force_n=[0.0, 0.0])
    assert flat["stick_force_per_g_n"] is None  # no pull: no figure, not a division by ~0
