"""The per-frame compensated law (feel/compensated.py) against the design it implements."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from loader_rt.analysis import Loop, compensated
from loader_rt.analysis.loop import plant_coefficients
from loader_rt.config import load_profile
from loader_rt.feel import compensated as law_mod
from loader_rt.feel.computer import FeelParams, spring_force
from loader_rt.messages import Axis


def _params(profile: str, **changes: object) -> FeelParams:
    """The profile's axis at T = 1/32 s with twice the continuous zeta = 0.7 damping
    (what a law that is stable on its own needs there)."""
    axis = load_profile(profile).axis(Axis.PITCH)
    k_eff = axis.gradient_n_per_m + axis.bob_weight_n_per_rad * axis.gearing_rad_per_m
    axis = dataclasses.replace(
        axis, hardware_damping_n_s_per_m=2 * 2 * 0.7 * math.sqrt(k_eff * axis.mass_kg), **changes)
    return FeelParams.from_axis(axis, 1 / 32)


def _closed_loop(p: FeelParams, law: law_mod.CompensatedLaw, n: int, *, mass_kg: float,
                 pilot_n: float = 1.0) -> np.ndarray:
    """The feel law on the brief's exact ZOH stick (section 2), unit step at n = 0."""
    a1, a2, a3 = (float(c) for c in plant_coefficients(
        np.float64(mass_kg), np.float64(p.hardware_damping_n_s_per_m), np.float64(p.period_s)))
    state = law_mod.CompensatedState(x_m=(0.0,) * (law.order - 1), q_n=(0.0,) * (law.order - 1))
    x = v = applied = 0.0
    xs = []
    for _ in range(n):
        xs.append(x)
        state, out = law_mod.step(law, p, state, x, v, applied)
        u = pilot_n - applied
        x, v = x + mass_kg * a1 * v + a2 * u, a3 * v + a1 * u
        applied = out.force_n
    return np.array(xs)


PROFILES = {"dms": ("dms-pitch", {}), "f5e": ("f5e-pitch", {}),
            "f5e-no-lag": ("f5e-pitch", {"actuator_lag_s": 0.0})}


@pytest.mark.parametrize("case", PROFILES)
@pytest.mark.parametrize("mass_factor", [1.0, 0.8, 1.2], ids=lambda f: f"mass*{f}")
def test_law_reproduces_the_design_recursion(case: str, mass_factor: float) -> None:
    profile, changes = PROFILES[case]
    p = _params(profile, **changes)
    law = law_mod.design_law(p)
    assert law.fold_bob == (case == "f5e-no-lag" or case == "dms")
    axis = dataclasses.replace(load_profile(profile).axis(Axis.PITCH), **changes)
    des = compensated.design_compensated(Loop(
        p.mass_kg, p.hardware_damping_n_s_per_m, axis.gradient_n_per_m, p.period_s,
        bob_weight_n_per_rad=axis.bob_weight_n_per_rad, gearing_rad_per_m=axis.gearing_rad_per_m,
        actuator_lag_s=axis.actuator_lag_s))
    m = p.mass_kg * mass_factor
    got = _closed_loop(p, law, 120, mass_kg=m) * des.k_effective_n_per_m
    np.testing.assert_allclose(got, compensated.step_response(des, 120, mass_kg=m),
                               rtol=1e-9, atol=1e-12)
    # the recursion's poles are the design's: an ARX fit of the response's order
    order = des.order + 2 + (1 if des.actuator_lag_s > 0 else 0)
    y = got[: 40]
    cols = [y[order - i - 1: y.size - i - 1] for i in range(order)]
    a = np.column_stack([*cols, np.ones(y.size - order)])
    coef, *_ = np.linalg.lstsq(a, y[order:], rcond=None)
    roots = np.roots(np.concatenate([[1.0], -coef[:order]]))
    ours = compensated.closed_loop_poles(des, mass_kg=m)
    for r in ours[np.abs(ours) > 1e-2]:
        assert np.min(np.abs(roots - r)) < 1e-5


def test_static_force_is_the_legacy_force_with_a_nonlinear_table() -> None:
    table = ((-0.15, -400.0), (-0.05, -87.5), (0.0, 0.0), (0.05, 87.5), (0.15, 400.0))
    p = _params("f5e-pitch", gradient_table=table, nz_c1_g=1.2)
    law = law_mod.design_law(p, position_m=0.02)
    assert law.spring_gradient_n_per_m == pytest.approx(1750.0)
    x = 0.02
    state = law_mod.seed(law, p, x, 0.0)
    applied = law_mod.ramp_force(law, state, x, 0.0)
    for _ in range(200):  # stick held at x: the law settles on the static force
        state, out = law_mod.step(law, p, state, x, 0.0, applied)
        applied = out.force_n
    static = spring_force(p, x) + out.bob_force_n
    assert out.force_n == pytest.approx(static, rel=1e-9)
    assert out.bob_force_n == pytest.approx(
        p.bob_weight_n_per_g * (0.2 + 1.1 * p.gearing_rad_per_m * x), rel=1e-9)


@pytest.mark.parametrize("case", PROFILES)
def test_seed_is_the_steady_ramp_history(case: str) -> None:
    """Run the law on a long prescribed ramp from rest; the seeded state at frame k
    gives the same command as the history accumulated over the ramp."""
    profile, changes = PROFILES[case]
    p = _params(profile, **changes)
    law = law_mod.design_law(p)
    v = 0.02
    c = v * p.period_s
    state = law_mod.CompensatedState(x_m=(0.0,) * (law.order - 1), q_n=(0.0,) * (law.order - 1))
    applied = 0.0
    for k in range(400):
        x = c * k
        state, out = law_mod.step(law, p, state, x, v, applied)
        applied = out.force_n
    x = c * 400
    seeded = law_mod.seed(law, p, x, v)
    _, ref = law_mod.step(law, p, state, x, v, applied)
    _, got = law_mod.step(law, p, seeded, x, v, law_mod.ramp_force(law, seeded, x, v))
    assert law_mod.ramp_force(law, seeded, x, v) == pytest.approx(applied, rel=1e-7)
    assert got.force_n == pytest.approx(ref.force_n, rel=1e-7)


def test_law_table_picks_the_nearest_design() -> None:
    p = _params("dms-pitch")
    table = law_mod.LawTable(p, [1500.0, 1751.26, 2000.0])
    assert table.law(1700.0).spring_gradient_n_per_m == 1751.26
    assert table.law(10.0).spring_gradient_n_per_m == 1500.0
    assert table.law(1900.0) == law_mod.design_law(p, gradient_n_per_m=2000.0)


def test_law_table_for_a_spring_table_covers_every_segment() -> None:
    table = ((-0.15, -297.5), (-0.05, -87.5), (0.0, 0.0), (0.05, 87.5), (0.15, 297.5))
    p = _params("dms-pitch", gradient_table=table)
    laws = law_mod.LawTable.for_spring(p)
    assert laws.gradients_n_per_m == pytest.approx((1750.0, 1925.0, 2100.0))
    assert laws.law_at(p, 0.1).spring_gradient_n_per_m == pytest.approx(2100.0)
    assert laws.law_at(p, 0.0).spring_gradient_n_per_m == pytest.approx(1750.0)
    assert laws.law_at(p, 0.05).spring_gradient_n_per_m == pytest.approx(1925.0)
