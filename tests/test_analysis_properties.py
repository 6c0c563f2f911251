"""Invariants of the analysis (hypothesis, bounded strategies, few examples)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from loader_rt.analysis import (
    Loop,
    continuous_frequency_response,
    continuous_step_response,
    continuous_stick_mode,
    design,
    estimate,
    is_stable,
    sampled_damping,
    sampled_frequency_response,
    sampled_stick_mode,
    stable_min_damping,
    step_response,
)

FAST = settings(max_examples=25, deadline=None)

masses = st.floats(0.3, 5.0)
gradients = st.floats(200.0, 8000.0)
zetas = st.floats(0.3, 1.2)
lags = st.sampled_from([0.0, 0.02, 0.05, 0.1])
bobs = st.sampled_from([0.0, 24.465, 48.93])


def _omega(m: float, k: float) -> float:
    return math.sqrt(k / m)


@FAST
@given(m=masses, k=gradients, zeta=zetas, k1=bobs, tau=lags)
# issue 9: critical damping with a slower, uncoupled actuator lag (continuous poles
# -10 and a double -14.14): the lag pole was taken as half of the stick mode
@example(m=1.0, k=200.0, zeta=1.0, k1=0.0, tau=0.1)
def test_small_period_approaches_continuous(m: float, k: float, zeta: float, k1: float,
                                            tau: float) -> None:
    wc = _omega(m, k + k1 * 3.2808)
    t = 2e-4 * 2 * math.pi / wc
    b = 2 * zeta * math.sqrt((k + k1 * 3.2808) * m)
    loop = Loop(m, b, k, t, bob_weight_n_per_rad=k1, gearing_rad_per_m=3.2808,
                actuator_lag_s=tau)
    # poles: the selected sampled stick mode continues from the continuous one
    # (compared as omega_n, zeta: near critical damping the pole pair itself is
    # ill-conditioned, a double root splits by sqrt of the perturbation).
    # Within 0.2 % / 0.005 at this T, or else converging: with the lag coupled
    # in by the bob weight, the stick and lag poles can nearly coincide and
    # then move like T**(1/2) or T**(1/3), not T; a wrongly selected pole pair
    # does not converge at all.
    mc = continuous_stick_mode(loop)
    wn_c, zeta_c = float(mc.omega_n_rad_per_s), float(mc.zeta)

    def errors(period_s: float) -> tuple[float, float]:
        ms = sampled_stick_mode(loop.replace(period_s=period_s))
        return abs(float(ms.omega_n_rad_per_s) / wn_c - 1), abs(float(ms.zeta) - zeta_c)

    err_wn, err_zeta = errors(t)
    if err_wn > 2e-3 or err_zeta > 5e-3:
        fine_wn, fine_zeta = errors(t / 8)
        assert fine_wn <= max(0.6 * err_wn, 2e-3), (err_wn, fine_wn)
        assert fine_zeta <= max(0.6 * err_zeta, 5e-3), (err_zeta, fine_zeta)
    # frequency response at 1 Hz and at omega_c
    for f in (1.0, wc / (2 * math.pi)):
        xs = complex(sampled_frequency_response(loop, f))
        xc = complex(continuous_frequency_response(loop, f))
        assert abs(xs - xc) / abs(xc) < 5e-3
    # b_sampled for the design zeta tends to the continuous value (no lag: exact formula)
    if tau == 0.0:
        b_s = float(sampled_damping(loop.replace(damping_n_s_per_m=0.0), zeta))
        assert b_s / b == pytest.approx(1.0, abs=5e-3)


@settings(max_examples=8, deadline=None)
@given(m=masses, k=gradients, zeta=st.floats(0.3, 1.3))
def test_small_period_step_overshoot_approaches_continuous(m: float, k: float,
                                                           zeta: float) -> None:
    wc = _omega(m, k)
    t = 5e-4 * 2 * math.pi / wc
    loop = Loop(m, 2 * zeta * math.sqrt(k * m), k, t)
    slowest = wc * (zeta - math.sqrt(zeta**2 - 1)) if zeta > 1 else zeta * wc
    n = int(16 / (slowest * t)) + 10
    sampled = estimate(step_response(loop, n)).overshoot
    cont = estimate(continuous_step_response(loop, n // 8, time_step_s=8 * t)).overshoot
    assert float(sampled) == pytest.approx(float(cont), abs=0.01)


@FAST
@given(m=masses, k=gradients, x=st.floats(0.01, 0.25), k1=bobs, tau=lags,
       b1=st.sampled_from([0.0, 10.0]))
# found by a random seed: b_min = 3.4e-4 N s/m, radius 1 - 1.1e-10 at 1.001 b_min
@example(m=2.58203125, k=3495.0, x=0.01, k1=24.465, tau=0.02, b1=10.0)
def test_stability_is_monotone_in_damping(m: float, k: float, x: float, k1: float, tau: float,
                                          b1: float) -> None:
    wc = _omega(m, k + k1 * 3.2808)
    t = x * 2 * math.pi / wc
    base = Loop(m, 0.0, k, t, software_damping_n_s_per_m=b1, bob_weight_n_per_rad=k1,
                gearing_rad_per_m=3.2808, actuator_lag_s=tau)
    b_min = float(stable_min_damping(base))
    grid = np.geomspace(1.0, 50 * math.sqrt(k * m), 200)
    stable = is_stable(base.replace(damping_n_s_per_m=grid))
    # once stable, stable for every larger damping, and the boundary is b_min
    first = int(np.argmax(stable))
    assert stable[first] and stable[first:].all()
    assert not stable[:first].any()
    if b_min > 0:
        # b_min is where the spectral radius crosses 1 exactly: test that boundary with
        # margin 0 (with the default 1e-9 margin a loop whose radius hardly moves with b,
        # e.g. b_min = 3e-4 N s/m, is still within the margin 0.1 % above b_min)
        assert bool(is_stable(base.replace(damping_n_s_per_m=b_min * 1.001), margin=0.0))
        assert not bool(is_stable(base.replace(damping_n_s_per_m=b_min * 0.999), margin=0.0))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_vectorised_and_scalar_paths_agree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    m = rng.uniform(0.5, 3.0, n)
    k = rng.uniform(300.0, 5000.0, n)
    x = rng.uniform(0.01, 0.25, n)
    k1 = rng.choice([0.0, 48.93], n)
    tau = rng.choice([0.0, 0.05], n)
    t = x * 2 * np.pi / np.sqrt((k + k1 * 3.2808) / m)
    loop = Loop(m, 0.0, k, t, bob_weight_n_per_rad=k1, gearing_rad_per_m=3.2808,
                actuator_lag_s=tau)
    vec = design(loop)
    b_vec = vec.b_sampled_n_s_per_m
    steps = step_response(loop.replace(damping_n_s_per_m=b_vec), 300).position
    for i in range(n):
        one = design(loop[i])
        assert float(one.b_sampled_n_s_per_m) == pytest.approx(b_vec[i], rel=1e-9)
        assert float(one.phase_lag_deg) == pytest.approx(vec.phase_lag_deg[i], rel=1e-9)
        assert float(one.force_error) == pytest.approx(vec.force_error[i], rel=1e-9)
        single = step_response(loop[i].replace(damping_n_s_per_m=b_vec[i]), 300).position
        np.testing.assert_allclose(single, steps[i], rtol=1e-12)


@FAST
@given(m=masses, k=gradients, x=st.floats(0.02, 0.25))
def test_design_reaches_target_and_extra_damping_grows_with_period(m: float, k: float,
                                                                  x: float) -> None:
    wc = _omega(m, k)
    periods = np.array([x, 1.1 * x]) * 2 * math.pi / wc
    d = design(Loop(m, 0.0, k, periods))
    assert np.all(d.damping_ratio > 1.0) and d.damping_ratio[1] > d.damping_ratio[0]
    assert np.all(d.frequency_ratio < 1.0)
    assert np.all(d.phase_lag_deg > 0)
    zeta = sampled_stick_mode(Loop(m, d.b_sampled_n_s_per_m, k, periods)).zeta
    np.testing.assert_allclose(zeta, 0.7, atol=1e-6)
    assert np.all(d.b_sampled_n_s_per_m > d.stable_min_damping_n_s_per_m)


def test_charts_are_nondimensional() -> None:
    # Figs. 10-11 depend only on omega_c T / 2 pi (not on m, K separately).
    x = np.array([0.05, 0.2])
    a = design(Loop(1.042, 0.0, 1751.26, x * 2 * np.pi / math.sqrt(1751.26 / 1.042)))
    b = design(Loop(3.0, 0.0, 500.0, x * 2 * np.pi / math.sqrt(500.0 / 3.0)))
    np.testing.assert_allclose(a.damping_ratio, b.damping_ratio, rtol=1e-8)
    np.testing.assert_allclose(a.frequency_ratio, b.frequency_ratio, rtol=1e-8)
