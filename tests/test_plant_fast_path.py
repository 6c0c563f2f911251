"""The closed-form loader sample (``n`` held-law inner steps as one affine map)
against the step-by-step integrator and against an independent per-step
reference built from scipy's ``expm``; near the stops and the force limit it
must hand over to the loop (events inside the sample)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from loader_rt.plant.dynamics import Drive, Law, PlantParams, PlantState, advance

PERIOD_S = 1.0 / 1024.0  # dms-pitch loader sample
N_INNER = 10


@dataclass(frozen=True)
class OpaqueConstant:
    """A constant pilot force that does not say so: forces the step-by-step loop."""

    value_n: float

    def force_n(self, t_s: float) -> float:
        return self.value_n

    def left_force_n(self, t_s: float) -> float:
        return self.value_n

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        return ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        return False


@dataclass(frozen=True)
class Constant(OpaqueConstant):
    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        return True


def reference(params: PlantParams, law: Law, fp: float, x: float, v: float, n: int,
              span_s: float) -> tuple[float, float, float]:
    """Brief section 7: the law sampled at each inner step start and held (ZOH),
    exact hardware response over the step (augmented matrix exponential)."""
    m, b = params.mass_kg, params.hardware_damping_n_s_per_m
    h = span_s / n
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 1] = -b / m
    aug[1, 2] = 1.0 / m
    e = expm(aug * h)
    z = np.array([x, v])
    f_law = 0.0
    for _ in range(n):
        f_law = law.value_n(float(z[0]), float(z[1]), 0.0)
        f_law = max(-params.force_limit_n, min(params.force_limit_n, f_law))
        z = e[:2, :2] @ z + e[:2, 2] * (fp - f_law)
    return float(z[0]), float(z[1]), f_law


params_st = st.builds(
    PlantParams,
    mass_kg=st.floats(0.3, 5.0),
    hardware_damping_n_s_per_m=st.floats(0.0, 300.0),
    inner_step_s=st.just(PERIOD_S / N_INNER),
    travel_m=st.just(0.15),
    stop_gradient_n_per_m=st.just(1e5),
    force_limit_n=st.just(500.0),
)
law_st = st.one_of(
    st.builds(Law.force, st.floats(-100.0, 100.0)),
    st.builds(Law.gradient, st.floats(0.0, 8000.0), st.floats(0.0, 100.0),
              st.floats(-0.02, 0.02), st.floats(-50.0, 50.0)),
)


@settings(max_examples=300, deadline=None)
@given(params=params_st, law=law_st, fp=st.floats(-60.0, 60.0),
       x=st.floats(-0.05, 0.05), v=st.floats(-1.0, 1.0), t0=st.floats(0.0, 100.0))
def test_closed_form_sample_equals_the_inner_loop(params: PlantParams, law: Law, fp: float,
                                                  x: float, v: float, t0: float) -> None:
    state = PlantState(x, v, 0.0, False, t0)
    drive = Drive(law)
    t1 = t0 + PERIOD_S
    fast = advance(state, params, drive, Constant(fp), t0, t1)
    loop = advance(state, params, drive, OpaqueConstant(fp), t0, t1)
    scale_x = max(abs(loop.position_m), 1e-6)
    scale_v = max(abs(loop.velocity_m_per_s), 1e-4)
    assert abs(fast.position_m - loop.position_m) <= 1e-12 * scale_x
    assert abs(fast.velocity_m_per_s - loop.velocity_m_per_s) <= 1e-12 * scale_v
    assert abs(fast.law_force_n - loop.law_force_n) <= 1e-12 * max(abs(loop.law_force_n), 1.0)
    assert fast.stuck is loop.stuck is False and fast.time_s == t1
    xr, vr, fr = reference(params, law, fp, x, v, N_INNER, t1 - t0)
    assert math.isclose(fast.position_m, xr, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(fast.velocity_m_per_s, vr, rel_tol=1e-9, abs_tol=1e-10)
    assert math.isclose(fast.law_force_n, fr, rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(0.1495, 0.16), v=st.floats(-2.0, 2.0), f=st.floats(-600.0, 600.0))
def test_near_a_stop_or_the_force_limit_the_loop_decides(x: float, v: float, f: float) -> None:
    """Where a stop contact or a limit may happen inside the sample, the result is
    still the step-by-step loop's (the closed form stands aside; a stop contact it
    missed would move the stick by millimetres)."""
    params = PlantParams(mass_kg=1.042, hardware_damping_n_s_per_m=20.0,
                         inner_step_s=PERIOD_S / N_INNER, travel_m=0.15,
                         stop_gradient_n_per_m=1e5, force_limit_n=500.0)
    state = PlantState(x, v, 0.0, False, 0.0)
    drive = Drive(Law.force(f))
    fast = advance(state, params, drive, Constant(5.0), 0.0, PERIOD_S)
    loop = advance(state, params, drive, OpaqueConstant(5.0), 0.0, PERIOD_S)
    assert abs(fast.position_m - loop.position_m) <= 1e-12 * abs(loop.position_m)
    assert abs(fast.velocity_m_per_s - loop.velocity_m_per_s) <= 1e-12 * max(
        abs(loop.velocity_m_per_s), 1e-3)
    assert fast.law_force_n == loop.law_force_n


def test_a_long_free_run_stays_on_the_loop_trajectory() -> None:
    """10 s of 1024 Hz samples of a lightly damped gradient law: the closed form
    does not drift away from the step-by-step loop (errors stay at rounding)."""
    params = PlantParams(mass_kg=1.042, hardware_damping_n_s_per_m=2.0,
                         inner_step_s=PERIOD_S / N_INNER, travel_m=0.15,
                         stop_gradient_n_per_m=1e5)
    drive = Drive(Law.gradient(1751.26, 0.5))
    fast = loop = PlantState(0.01, 0.0)
    worst = 0.0
    for i in range(10 * 1024):
        t0, t1 = i * PERIOD_S, (i + 1) * PERIOD_S
        fast = advance(fast, params, drive, Constant(3.0), t0, t1)
        loop = advance(loop, params, drive, OpaqueConstant(3.0), t0, t1)
        worst = max(worst, abs(fast.position_m - loop.position_m))
    assert worst <= 1e-12 * 0.01
