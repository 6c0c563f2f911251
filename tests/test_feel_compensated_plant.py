"""The compensated law closing the loop on the virtual loader's own dynamics
(``plant/dynamics.advance``, inner servo steps, held force command one frame late):
the pure-code counterpart of ``loader-rt run --sim --mode compensated``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from loader_rt.analysis import Loop, compensated
from loader_rt.config import load_profile
from loader_rt.feel import compensated as law_mod
from loader_rt.feel.computer import FeelParams, spring_force
from loader_rt.messages import Axis
from loader_rt.plant.dynamics import ConstantPilot, Drive, Law, PlantParams, PlantState, advance

T = 1 / 32


def _axis(profile: str):  # type: ignore[no-untyped-def]
    axis = load_profile(profile).axis(Axis.PITCH)
    k_eff = axis.gradient_n_per_m + axis.bob_weight_n_per_rad * axis.gearing_rad_per_m
    return dataclasses.replace(
        axis, hardware_damping_n_s_per_m=2 * 2 * 0.7 * math.sqrt(k_eff * axis.mass_kg))


def _run(axis, plant_mass_kg: float, pilot_n: float, frames: int, *,  # type: ignore[no-untyped-def]
         travel_m: float = math.inf, fade_frames: int = 0,
         ) -> tuple[np.ndarray, np.ndarray, law_mod.CompensatedLaw]:
    p = FeelParams.from_axis(axis, T)
    law = law_mod.design_law(p)
    plant = PlantParams(mass_kg=plant_mass_kg,
                        hardware_damping_n_s_per_m=axis.hardware_damping_n_s_per_m,
                        inner_step_s=1e-4, travel_m=travel_m, stop_gradient_n_per_m=1e5)
    st = PlantState()
    state = law_mod.seed(law, p, 0.0, 0.0)
    pilot = ConstantPilot(pilot_n)
    published = 0.0
    xs, fs = [], []
    for k in range(frames):
        # frame k: publish the command computed at frame k - 1 (the loader holds it
        # during [kT, (k+1)T)), sample, compute the next one
        x, v = st.position_m, st.velocity_m_per_s
        xs.append(x)
        state, out = law_mod.step(law, p, state, x, v, published)
        fs.append(out.force_n)
        st = advance(st, plant, Drive(target=Law.force(published)), pilot, k * T, (k + 1) * T)
        gain = min(1.0, (k + 1) / fade_frames) if fade_frames else 1.0
        published = gain * out.force_n
    return np.array(xs), np.array(fs), law


def _design(axis) -> compensated.CompensatedDesign:  # type: ignore[no-untyped-def]
    return compensated.design_compensated(Loop(
        axis.mass_kg, axis.hardware_damping_n_s_per_m, axis.gradient_n_per_m, T,
        bob_weight_n_per_rad=axis.bob_weight_n_per_rad,
        gearing_rad_per_m=axis.gearing_rad_per_m, actuator_lag_s=axis.actuator_lag_s))


def _arx_poles(y: np.ndarray, order: int) -> np.ndarray:
    cols = [y[order - i - 1: y.size - i - 1] for i in range(order)]
    a = np.column_stack([*cols, np.ones(y.size - order)])
    coef, *_ = np.linalg.lstsq(a, y[order:], rcond=None)
    return np.roots(np.concatenate([[1.0], -coef[:order]]))


@pytest.mark.parametrize("profile", ["dms-pitch", "f5e-pitch"])
@pytest.mark.parametrize("mass_factor", [1.0, 0.8, 1.2], ids=lambda f: f"plant-mass*{f}")
def test_virtual_loader_shows_the_designed_poles(profile: str, mass_factor: float) -> None:
    axis = _axis(profile)
    m = axis.mass_kg * mass_factor
    # one frame delay in the model: the command computed from x[k] acts during frame k+1
    xs, _, _ = _run(axis, m, 10.0, 40)
    des = _design(axis)
    k_eff = des.k_effective_n_per_m
    assert xs[-1] * k_eff / 10.0 == pytest.approx(1.0, abs=1e-6)  # exact static stiffness
    order = des.order + 2 + (1 if des.actuator_lag_s > 0 else 0)
    roots = _arx_poles(xs[:30] / xs[-1], order)
    mode = compensated.tracked_mode(des, mass_factor=mass_factor)
    pair = np.exp(mode.pole_s * T)
    got = roots[np.argmin(np.abs(roots - pair))]
    s = complex(np.log(got) / T)
    assert abs(s) == pytest.approx(mode.omega_n_rad_per_s, rel=0.01)
    assert -s.real / abs(s) == pytest.approx(mode.zeta, rel=0.01)
    assert abs(s) / math.sqrt(k_eff / m) >= 0.9
    fitted = compensated.fit_pair(xs[:30], des)  # the toolkit's identification agrees
    assert fitted.omega_n_rad_per_s == pytest.approx(abs(s), rel=1e-6)
    if mass_factor == 1.0:
        assert abs(s) / math.sqrt(k_eff / m) == pytest.approx(1.0, abs=1e-3)
        assert -s.real / abs(s) == pytest.approx(0.7, abs=5e-3)


@pytest.mark.parametrize("profile", ["dms-pitch", "f5e-pitch"])
def test_stick_held_at_the_stop_settles(profile: str) -> None:
    """A pilot pushing the stick into the stop (a stiff end spring) opens the
    compensated loop in effect; a law that is stable on its own settles on the static
    force instead of running away."""
    axis = _axis(profile)
    xs, fs, law = _run(axis, axis.mass_kg, 450.0, 200, travel_m=0.05)
    assert xs.max() < 0.06
    p = FeelParams.from_axis(axis, T)
    x = xs[-1]
    bob = p.bob_weight_n_per_g * (p.nz_c1_g - 1.0 + p.nz_c2_g_per_rad * p.gearing_rad_per_m * x)
    assert abs(fs[-1] - (spring_force(p, x) + bob)) < 1e-3 * abs(fs[-1])
    assert np.all(np.abs(fs) < 3 * 450.0)
    assert law.order == 4


@pytest.mark.parametrize("profile", ["dms-pitch", "f5e-pitch"])
def test_fade_in_by_output_gain_with_the_pilot_pushing(profile: str) -> None:
    """Engage with a 0.2 s fade (gain ramp on the published force, the law recording
    what was published) while the pilot already pushes: no runaway, exact settling."""
    axis = _axis(profile)
    xs, _, _ = _run(axis, axis.mass_kg, 10.0, 120, fade_frames=round(0.2 / T))
    k_eff = axis.gradient_n_per_m + axis.bob_weight_n_per_rad * axis.gearing_rad_per_m
    assert xs[-1] * k_eff / 10.0 == pytest.approx(1.0, abs=1e-6)
    # during the fade the stick is softer, so it moves further, but boundedly
    assert np.max(np.abs(xs)) * k_eff / 10.0 < 2.0


def _run_late(axis, delay_s: float, designed_for_s: float, frames: int = 60  # type: ignore[no-untyped-def]
              ) -> np.ndarray:
    """As :func:`_run`, but the frame uses the state sampled ``delay_s`` before its instant."""
    p = FeelParams.from_axis(axis, T)
    law = law_mod.design_law(p, sample_delay_s=designed_for_s)
    plant = PlantParams(mass_kg=axis.mass_kg,
                        hardware_damping_n_s_per_m=axis.hardware_damping_n_s_per_m,
                        inner_step_s=1e-4)
    pilot = ConstantPilot(10.0)
    st = PlantState()
    state = law_mod.seed(law, p, 0.0, 0.0)
    held = published = 0.0  # held: the command of the frame before (until kT)
    xs = []
    for k in range(frames):
        t0 = k * T - delay_s
        x, v = st.position_m, st.velocity_m_per_s  # sampled at kT - delay
        xs.append(x)
        if delay_s > 0:
            st = advance(st, plant, Drive(target=Law.force(held)), pilot if k else
                         ConstantPilot(0.0), t0, k * T)
        state, out = law_mod.step(law, p, state, x, v, published)
        st = advance(st, plant, Drive(target=Law.force(published)), pilot, k * T,
                     (k + 1) * T - delay_s)
        held, published = published, out.force_n
    return np.array(xs)


@pytest.mark.parametrize("profile", ["dms-pitch", "f5e-pitch"])
def test_a_known_sample_age_is_designed_for(profile: str) -> None:
    """The loader's state is one 1024 Hz sample old at the frame instant: ignoring it
    costs several per cent of frequency and damping; designing for it restores the pair."""
    axis = _axis(profile)
    age = 1 / 1024
    des = compensated.design_compensated(Loop(
        axis.mass_kg, axis.hardware_damping_n_s_per_m, axis.gradient_n_per_m, T,
        bob_weight_n_per_rad=axis.bob_weight_n_per_rad,
        gearing_rad_per_m=axis.gearing_rad_per_m, actuator_lag_s=axis.actuator_lag_s),
        sample_delay_s=age)
    xs = _run_late(axis, age, age)
    got = compensated.fit_pair(xs[1:40] / xs[-1], des)
    assert got.omega_n_rad_per_s / des.omega_c_rad_per_s == pytest.approx(1.0, abs=2e-3)
    assert got.zeta == pytest.approx(0.7, abs=3e-3)
    np.testing.assert_allclose(compensated.step_response(des, 60) / des.k_effective_n_per_m,
                               xs / 10.0, rtol=1e-6, atol=1e-12)
    ignored = compensated.fit_pair(_run_late(axis, age, 0.0)[1:40] / xs[-1], des)
    assert abs(ignored.zeta - 0.7) > 0.03
