"""The run summary's identified stick mode against the analysis toolkit's poles,
over a grid of frame periods and hardware dampings, overdamped loops included:
an overdamped response is reported as overdamped, never as a fitted oscillation."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from loader_rt.analysis import Loop, continuous_stick_mode, is_stable, sampled_stick_mode
from loader_rt.config import load_profile
from loader_rt.messages import CommandMode
from loader_rt.runtime.daemon import RunOptions, run
from loader_rt.runtime.summary import identify_stick_mode, step_summary

M, K = 1.042, 1751.26  # dms-pitch, brief section 3


def _pitch(mode: CommandMode, period_s: float, damping: float) -> dict[str, Any]:
    profile = load_profile("dms-pitch").replace(mode=mode, period_s=period_s)
    profile = profile.replace_axes(hardware_damping_n_s_per_m=damping)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=3.0, pilot="step:20")
    summary = asyncio.run(run(profile, options, say=lambda text: None))
    return dict(summary["axes"]["pitch"])


LEGACY_GRID = [(t, b) for t in (1 / 64, 1 / 32, 1 / 16) for b in (110.0, 171.04, 205.0, 300.0)
               if bool(is_stable(Loop(M, b, K, t)))]


@pytest.mark.parametrize(("period", "damping"), LEGACY_GRID,
                         ids=[f"T1/{round(1 / t)}-b{b:g}" for t, b in LEGACY_GRID])
def test_legacy_summary_matches_the_sampled_loop_poles(period: float, damping: float) -> None:
    pitch = _pitch(CommandMode.LEGACY, period, damping)
    mode = sampled_stick_mode(Loop(M, damping, K, period))
    wn, zeta = float(mode.omega_n_rad_per_s), float(mode.zeta)
    assert pitch["omega_n"] is not None and pitch["zeta"] is not None
    if zeta < 0.95:
        assert pitch["response"] == "oscillatory"
        assert pitch["omega_n"] == pytest.approx(wn, rel=0.01)
        assert pitch["zeta"] == pytest.approx(zeta, abs=0.01)
    elif zeta > 1.05:
        assert pitch["response"] == "overdamped"
        assert pitch["zeta"] >= 1.0
        assert pitch["omega_n"] == pytest.approx(wn, rel=0.05)
        assert pitch["zeta"] == pytest.approx(zeta, abs=0.05)
        assert pitch["overshoot"] <= 1.001
        assert pitch["omega_n_peaks"] is None and pitch["zeta_peaks"] is None
    else:  # near critical damping either reading is right, the numbers still agree
        assert pitch["zeta"] == pytest.approx(zeta, abs=0.05)


def _gradient_model(period: float, damping: float) -> Loop:
    """The loop the feel computer designs in gradient mode: K and
    b = max(0, 2 zeta sqrt(K m) - b_hw) rendered continuously (brief section 6)."""
    b_cmd = max(0.0, 2 * 0.7 * math.sqrt(K * M) - damping)
    return Loop(M, damping, K, period, software_damping_n_s_per_m=b_cmd)


GRADIENT_GRID = [(t, b) for t in (1 / 64, 1 / 32) for b in (10.0, 60.0, 110.0, 171.04, 300.0)]


@pytest.mark.parametrize(("period", "damping"), GRADIENT_GRID,
                         ids=[f"T1/{round(1 / t)}-b{b:g}" for t, b in GRADIENT_GRID])
def test_gradient_summary_matches_the_continuous_loop_poles(period: float, damping: float
                                                            ) -> None:
    pitch = _pitch(CommandMode.GRADIENT, period, damping)
    mode = continuous_stick_mode(_gradient_model(period, damping))
    wn, zeta = float(mode.omega_n_rad_per_s), float(mode.zeta)
    if zeta < 0.95:
        assert pitch["response"] == "oscillatory"
        assert pitch["omega_n"] == pytest.approx(wn, rel=0.01)
        assert pitch["zeta"] == pytest.approx(zeta, abs=0.02)
    elif zeta < 2.5:
        assert pitch["response"] == "overdamped"
        assert pitch["zeta"] >= 1.0
        assert pitch["zeta"] == pytest.approx(zeta, rel=0.05)
        assert pitch["omega_n"] == pytest.approx(wn, rel=0.05)
        assert pitch["omega_n_peaks"] is None
    else:
        # so overdamped that the fast pole is a few 10 um steps for a few ms: the
        # response says overdamped, and an equivalent mode, if any, is overdamped too
        assert pitch["response"] == "overdamped"
        assert pitch["zeta"] is None or pitch["zeta"] >= 1.0
        assert pitch["omega_n_peaks"] is None


def test_the_issue_case_is_overdamped_not_a_fast_oscillation() -> None:
    """``run --sim --period 0.015625``: the toolkit's poles say overdamped (zeta 1.16,
    omega_n 29.8 rad/s); the summary once reported a 158 rad/s mode with zeta 0.2."""
    pitch = _pitch(CommandMode.LEGACY, 1 / 64, 171.04)
    assert pitch["response"] == "overdamped"
    assert pitch["zeta"] == pytest.approx(1.157, abs=0.05)
    assert pitch["omega_n"] == pytest.approx(29.8, rel=0.05)


def test_three_axis_peaks_are_not_read_from_quantisation_steps() -> None:
    profile = load_profile("three-axis-1khz")
    options = RunOptions(sim=True, simulated_clock=True, duration_s=2.0, pilot="step:20")
    axes = asyncio.run(run(profile, options, say=lambda text: None))["axes"]
    for name, a in axes.items():
        # the second peak of a zeta = 0.7 response is about one 10 um position step
        assert a["omega_n_peaks"] is None or a["omega_n_peaks"] < 100.0, name
        assert a["zeta_peaks"] is None or 0.0 < a["zeta_peaks"] < 1.0, name
        assert a["response"] == "oscillatory"
        assert a["frequency_ratio"] == pytest.approx(1.0, abs=0.03), name


# ---------------------------------------------------------------------------- the fit alone


def _second_order(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    """Closed-form unit step of omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)."""
    if zeta < 1.0:
        wd = wn * math.sqrt(1 - zeta**2)
        return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    r = wn * math.sqrt(zeta**2 - 1)
    s1, s2 = -zeta * wn + r, -zeta * wn - r
    return 1 - (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)


@pytest.mark.parametrize("zeta", [0.1, 0.4, 0.7, 0.9, 1.3, 2.5])
@pytest.mark.parametrize("quantum", [0.0, 1e-3], ids=["exact", "quantised"])
def test_identification_of_a_sampled_second_order_step(zeta: float, quantum: float) -> None:
    wn, dt = 41.0, 1 / 1024
    t = np.arange(1200) * dt
    y = _second_order(t, wn, zeta)
    if quantum:
        y = np.round(y / quantum) * quantum
    lag = max(1, round(0.4 / (wn * dt)))
    got_wn, got_zeta, response = identify_stick_mode(t, y, order=2, lag=lag)
    assert response == ("oscillatory" if zeta < 1 else "overdamped")
    # the fast pole of a strongly overdamped step carries little of it: 5 % when quantised
    tol = 1e-6 if not quantum else (0.02 if zeta < 1 else 0.05)
    assert got_wn == pytest.approx(wn, rel=tol)
    assert got_zeta == pytest.approx(zeta, rel=tol)


def test_summary_of_a_long_3_axis_sized_run_is_cheap_in_memory() -> None:
    """The fit works on O(N) arrays (no grid of models): 10 s at 1 kHz in a few MB."""
    import tracemalloc

    dt = 1e-3
    t = np.arange(11_000) * dt
    x = 0.0114 * _second_order(np.maximum(t - 0.5, 0.0), 41.0, 0.7)
    tracemalloc.start()
    out = step_summary(frame_time_s=t, frame_position_m=x, loader_time_s=t, loader_position_m=x,
                       t_step_s=0.5, t_end_s=10.5, amplitude_n=20.0,
                       static_gradient_n_per_m=20.0 / 0.0114, mass_kg=1.042)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert out["response"] == "oscillatory" and out["zeta"] == pytest.approx(0.7, abs=1e-3)
    assert peak < 20e6


def test_model_pole_figures_are_reported_beside_the_identified_ones() -> None:
    """With the toolkit's loop of the axis the summary carries its stick mode too
    (the daemon can pass ``guard.loop_of(axis, T)``): here the brief's recursion."""
    from loader_rt.analysis import step_response

    loop = Loop(M, 171.04, K, 1 / 64)
    rec = step_response(loop, 200)
    t = rec.time_s + 1.0
    x = rec.position / K * 20.0
    out = step_summary(frame_time_s=t, frame_position_m=x, loader_time_s=None,
                       loader_position_m=None, t_step_s=1.0, t_end_s=float(t[-1]),
                       amplitude_n=20.0, static_gradient_n_per_m=K, mass_kg=M, legacy_order=4,
                       model=loop)
    mode = sampled_stick_mode(loop)
    assert out["omega_n_poles"] == pytest.approx(float(mode.omega_n_rad_per_s), abs=1e-5)
    assert out["zeta_poles"] == pytest.approx(float(mode.zeta), abs=1e-5)
    # the exact (unquantised) recursion is identified exactly, overdamped as it is
    assert out["response"] == "overdamped"
    assert out["omega_n"] == pytest.approx(out["omega_n_poles"], rel=1e-4)
    assert out["zeta"] == pytest.approx(out["zeta_poles"], rel=1e-4)
