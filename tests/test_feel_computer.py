"""The feel computer against the brief's recursion and its own invariants."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loader_rt.config import load_profile
from loader_rt.feel.computer import FeelParams, FeelState, gradient_force, spring_force, step
from loader_rt.messages import Axis


def _params(**changes: float) -> FeelParams:
    axis = load_profile("f5e-pitch").axis(Axis.PITCH)
    axis = dataclasses.replace(axis, **changes)
    return FeelParams.from_axis(axis, 1 / 32)


def test_legacy_force_follows_the_brief_recursion() -> None:
    """Close the loop with the brief's exact ZOH plant (section 2) and compare
    the feel computer's force with u[n] written out from the brief."""
    p = _params(software_damping_n_s_per_m=20.0)
    m, b, k, t = p.mass_kg, p.hardware_damping_n_s_per_m, p.gradient_n_per_m, p.period_s
    k1, k2, tau = p.bob_weight_n_per_rad, p.gearing_rad_per_m, 0.05
    a3 = math.exp(-b * t / m)
    a1 = (1 - a3) / b
    a2 = (t - m * a1) / b
    a4 = math.exp(-t / tau)
    a5 = k2 * (1 - a4)
    # brief recursion, unit step in stick force
    x, v, xp, vp, de = 0.0, 0.0, 0.0, 0.0, 0.0
    ref = []
    for _ in range(60):
        de = a4 * de + a5 * xp
        u = 1 - k * xp - 20.0 * vp - k1 * de
        ref.append(x)
        xp, vp = x, v
        x, v = x + m * a1 * v + a2 * u, a3 * v + a1 * u
    # same plant, feedback from the feel computer (computed now, applied next frame)
    state = FeelState()
    x, v, pending = 0.0, 0.0, 0.0
    got = []
    for _ in range(60):
        u = 1 - pending
        got.append(x)
        state, out = step(p, state, x, v)
        pending = out.force_n
        x, v = x + m * a1 * v + a2 * u, a3 * v + a1 * u
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-0.1, 0.1), v=st.floats(-1, 1), de=st.floats(-0.5, 0.5))
def test_gradient_form_renders_the_same_spring_and_bob_force(x: float, v: float, de: float) -> None:
    """Away from the centre guard, K_eff (x - x0) + F_ff reproduces spring +
    bob weight exactly, so switching modes moves no force (bumpless)."""
    p = _params(nz_c1_g=1.2)
    _, out = step(p, FeelState(delta_e_rad=de), x, v)
    static = out.spring_force_n + out.bob_force_n
    if abs(x) > p.x_guard_m and out.gradient_n_per_m > 0:
        assert gradient_force(out, x, 0.0) == pytest.approx(static, rel=1e-9, abs=1e-9)
    # the trim part of n_z is offset force, never gradient
    assert out.offset_force_n == pytest.approx(p.bob_weight_n_per_g * 0.2)


def test_gradient_guard_near_centre_uses_static_gradient() -> None:
    p = _params()
    _, out = step(p, FeelState(), 0.0, 0.0)
    assert out.gradient_n_per_m == pytest.approx(
        p.gradient_n_per_m + p.bob_weight_n_per_rad * p.gearing_rad_per_m
    )
    assert math.isfinite(out.gradient_n_per_m)


def test_gradient_damping_for_target_zeta_less_hardware() -> None:
    p = _params(hardware_damping_n_s_per_m=10.0, bob_weight_n_per_g=0.0)
    _, out = step(p, FeelState(), 0.05, 0.0)
    b_total = 2 * 0.7 * math.sqrt(p.gradient_n_per_m * p.mass_kg)
    assert out.damping_n_s_per_m == pytest.approx(b_total - 10.0)
    # hardware damping above the target: never a negative command
    p = _params(hardware_damping_n_s_per_m=500.0)
    _, out = step(p, FeelState(), 0.05, 0.0)
    assert out.damping_n_s_per_m == 0.0


def test_nonlinear_table_and_force_limit() -> None:
    axis = dataclasses.replace(
        load_profile("dms-pitch").axis(Axis.PITCH),
        gradient_table=((-0.1, -300.0), (0.0, 0.0), (0.05, 50.0), (0.1, 250.0)),
        force_limit_n=200.0,
    )
    p = FeelParams.from_axis(axis, 0.01)
    assert spring_force(p, 0.025) == pytest.approx(25.0)
    assert spring_force(p, 0.075) == pytest.approx(150.0)
    assert spring_force(p, 0.12) == pytest.approx(330.0)  # extrapolated end segment
    _, out = step(p, FeelState(), 0.12, 0.0)
    assert out.force_n == 200.0
