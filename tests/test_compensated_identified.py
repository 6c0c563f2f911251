"""The compensated pair identified through the plant (loader_rt.analysis.compensated.
identified): exact on the design's own mismatched loop (cases I and II), the same minimum
as scipy's least_squares, the pair of the toolkit's closed-loop poles on that plant, and
far better conditioned than a free ARX fit of the loop's order."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from loader_rt.analysis.compensated import (
    closed_loop_poles,
    design_compensated,
    fit_pair,
    fit_plant,
    model_response,
    step_response,
    target_s,
)
from loader_rt.analysis.loop import Loop
from loader_rt.errors import AnalysisError

M, B, K, T = 1.042, 171.04, 1751.26, 1 / 32  # brief: the DMS pitch axis


@pytest.fixture(scope="module")
def des():  # type: ignore[no-untyped-def]
    return design_compensated(Loop(M, B, K, T), zeta=0.7)


def _pair_of_poles(des, m: float, b: float) -> complex:  # type: ignore[no-untyped-def]
    """The root of the toolkit's closed-loop poles on (m, b) that the designed pair
    becomes, followed by small steps from the design's plant (not the root nearest
    the designed pole: under a large mismatch that can be another)."""
    pole = target_s(des)
    for f in np.linspace(0.0, 1.0, 81)[1:]:
        z = closed_loop_poles(des, mass_kg=M * (m / M) ** f, damping_n_s_per_m=B + (b - B) * f)
        s = np.log(z[np.abs(z) > 1e-9].astype(complex)) / des.period_s
        pole = complex(s[np.argmin(np.abs(s - pole))])
    return pole


@settings(max_examples=25, deadline=None)
@given(mass=st.floats(0.75, 1.35), damping=st.floats(60.0, 260.0), asynchronous=st.booleans())
def test_the_mismatched_plant_is_recovered_exactly(des, mass: float, damping: float,  # type: ignore[no-untyped-def]
                                                   asynchronous: bool) -> None:
    m, b = M * mass, damping
    # a stable loop (a run on an unstable one is a fault, its response no figure)
    assume(np.max(np.abs(closed_loop_poles(des, mass_kg=m, damping_n_s_per_m=b))) < 0.98)
    y = model_response(des, 48, m, b, asynchronous=asynchronous)
    fitted = fit_plant(y, des, asynchronous=asynchronous)
    assert fitted.mass_kg == pytest.approx(m, rel=1e-6)
    assert fitted.damping_n_s_per_m == pytest.approx(b, rel=1e-6)
    assert fitted.rms < 1e-9
    # the pair: the toolkit's closed-loop poles of the law on that plant
    pair = _pair_of_poles(des, m, b)
    assert fitted.mode.omega_n_rad_per_s == pytest.approx(abs(pair), rel=1e-6)
    assert fitted.mode.zeta == pytest.approx(-pair.real / abs(pair), rel=1e-6)


def test_case_one_is_the_designs_step_response(des) -> None:  # type: ignore[no-untyped-def]
    np.testing.assert_allclose(model_response(des, 40, M, B), step_response(des, 40),
                               rtol=0, atol=1e-15)


def test_a_noisy_response_has_scipys_minimum(des) -> None:  # type: ignore[no-untyped-def]
    """An independent optimiser (scipy's trust-region least squares) on the same
    residual finds the same plant."""
    rng = np.random.default_rng(7)
    y = model_response(des, 48, 0.9 * M, 140.0) + rng.normal(0.0, 3e-4, 48)
    ours = fit_plant(y, des)
    ref = least_squares(lambda p: model_response(des, 48, p[0], p[1]) - y, x0=[M, B],
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert ref.success
    assert ours.mass_kg == pytest.approx(ref.x[0], rel=1e-5)
    assert ours.damping_n_s_per_m == pytest.approx(ref.x[1], rel=1e-5)
    assert ours.rms == pytest.approx(math.sqrt(2 * ref.cost / 48), rel=1e-4)


def test_far_better_conditioned_than_a_free_arx_fit(des) -> None:  # type: ignore[no-untyped-def]
    """1e-4 of the static deflection in noise (a 10-um sensor on a 11-mm step): the
    pair through the plant stays within 0.2 % where the free ARX fit of the loop's
    order spreads over percent (T = 1/32: the pair is spent in about ten frames)."""
    rng = np.random.default_rng(3)
    y0 = step_response(des, 48)
    wn = abs(target_s(des))
    plant, arx = [], []
    for _ in range(60):
        y = y0 + rng.normal(0.0, 1e-4, y0.size)
        plant.append(fit_plant(y, des).mode.omega_n_rad_per_s / wn - 1.0)
        arx.append(fit_pair(y, des).omega_n_rad_per_s / wn - 1.0)
    assert np.max(np.abs(plant)) < 0.002
    assert np.std(arx) > 10 * np.std(plant)


@pytest.mark.parametrize("y", [np.zeros(4), np.full(20, np.nan)], ids=["short", "nan"])
def test_no_fit_of_what_is_not_a_response(des, y: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(AnalysisError):
        fit_plant(y, des)


@pytest.mark.parametrize("case", ["saturated", "half-force", "legacy-law", "first-order"])
def test_a_response_the_loop_does_not_explain_is_refused(des, case: str) -> None:  # type: ignore[no-untyped-def]
    """Not this loop's response: an AnalysisError (the summary falls back to ARX), never
    another exception or a plant."""
    y = step_response(des, 48)
    t = np.arange(48) * T
    y = {"saturated": np.minimum(y, 0.9), "half-force": 0.5 * y,
         "legacy-law": 1.0 - np.exp(-15.0 * t) * np.cos(20.0 * t),
         "first-order": 1.0 - np.exp(-t / 0.02)}[case]
    with pytest.raises(AnalysisError):
        fit_plant(y, des)


def test_the_pair_is_followed_to_the_fitted_plant_not_the_nearest_root() -> None:
    """F-5E pitch (bob weight, actuator lag), b = 110, the stick 25 % heavier: another
    root comes nearer the designed pole than the pair's own; the pair reported is the
    designed pair followed to the plant (the toolkit's tracked_mode)."""
    from loader_rt.analysis.compensated import stick_mode, tracked_mode
    from loader_rt.config import load_profile
    from loader_rt.runtime import guard

    f5e = guard.check_compensated(load_profile("f5e-pitch").replace(
        compensated=True, period_s=1 / 32).replace_axes(hardware_damping_n_s_per_m=110.0))[0]
    m = f5e.mass_kg * 1.25
    fitted = fit_plant(model_response(f5e, 64, m, 110.0), f5e)
    assert fitted.mass_kg == pytest.approx(m, rel=1e-6)
    followed = tracked_mode(f5e, mass_factor=1.25)
    nearest = stick_mode(f5e, mass_kg=m, damping_n_s_per_m=110.0, near_s=target_s(f5e))
    assert abs(nearest.omega_n_rad_per_s / followed.omega_n_rad_per_s - 1.0) > 0.2  # (the trap)
    assert fitted.mode.omega_n_rad_per_s == pytest.approx(followed.omega_n_rad_per_s, rel=1e-3)
    assert fitted.mode.zeta == pytest.approx(followed.zeta, abs=1e-3)
