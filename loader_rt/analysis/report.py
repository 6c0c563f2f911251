"""The summaries ``loader-rt analyze`` prints, JSON-ready: the step response of a sampled
loop (``analyze step``), the design quantities of Figs. 10-13 (``analyze design``) and
their compensated-mode counterparts. The CLI parses and prints; the numbers are made
here (and by ``tools/`` that want the same figures)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from loader_rt.analysis import compensated as _comp
from loader_rt.analysis.design import design, stable_min_damping
from loader_rt.analysis.loop import (
    Loop,
    continuous_stick_mode,
    is_stable,
    sampled_stick_mode,
    spectral_radius,
)
from loader_rt.analysis.numeric import finite_or_none
from loader_rt.analysis.step import (
    async_initial_state,
    continuous_step_response,
    estimate,
    step_response,
)

MAX_STEP_SAMPLES = 200_000
"""Most samples of a step response (the automatic length and ``analyze step --samples``):
6250 s at T = 1/32 s, ~10 MB of arrays."""


def auto_samples(radius: float) -> int:
    """Samples for a step response whose slowest pole has ``|z| = radius`` to decay to
    1e-7 (60 more, 200 .. 200 000; 400 for an unstable loop)."""
    if not radius < 1.0:
        return 400
    n = math.log(1e-7) / math.log(max(radius, 1e-12))
    return int(min(max(n + 60, 200), MAX_STEP_SAMPLES))


def step_report(loop: Loop, *, case: str = "sync", samples: int | None = None) -> dict[str, Any]:
    """The ``analyze step`` result for one (scalar) loop as a JSON-ready dict."""
    radius = float(spectral_radius(loop))
    stable = bool(is_stable(loop))
    n = samples if samples is not None else auto_samples(radius)
    est = estimate(step_response(loop, n, case=case))  # type: ignore[arg-type]
    mode = sampled_stick_mode(loop)
    cont_mode = continuous_stick_mode(loop)
    settle_s = 12.0 / max(float(-cont_mode.pole_s.real), 1e-3) if math.isfinite(
        float(cont_mode.pole_s.real)) else 10.0
    h = float(loop.period) / 16.0
    n_cont = int(min(max(settle_s / h, 400), 200_000))
    cont = estimate(continuous_step_response(loop, n_cont, time_step_s=h))
    result: dict[str, Any] = {
        "stable": stable,
        "overshoot": finite_or_none(est.overshoot) if stable else None,
        "omega_n": finite_or_none(est.omega_n_rad_per_s) if stable else None,
        "zeta": finite_or_none(est.zeta) if stable else None,
        "omega_d": finite_or_none(est.omega_d_rad_per_s) if stable else None,
        "omega_n_poles": finite_or_none(mode.omega_n_rad_per_s),
        "zeta_poles": finite_or_none(mode.zeta),
        "spectral_radius": radius,
        "omega_c": float(loop.omega_c_rad_per_s),
        "continuous_overshoot": finite_or_none(cont.overshoot),
        "continuous_omega_n_poles": finite_or_none(cont_mode.omega_n_rad_per_s),
        "continuous_zeta_poles": finite_or_none(cont_mode.zeta),
        "stable_min_damping": finite_or_none(stable_min_damping(loop)),
        "case": case,
        "samples": n,
        "units": "SI: rad/s, N s/m; overshoot = peak position / static position",
    }
    return result


def compensated_design_report(des: _comp.CompensatedDesign) -> dict[str, Any]:
    """``analyze design --mode compensated``: the design's summary and the largest pole
    of the law on its own."""
    out = _comp.summary(des)
    out["law_pole_radius"] = _comp.law_pole_radius(des)
    return out


def compensated_step_report(des: _comp.CompensatedDesign, *, case: str = "sync",
                            samples: int | None = None) -> dict[str, Any]:
    """``analyze step --mode compensated``: the design summary plus the step response."""
    out = _comp.summary(des)
    radius = float(out["spectral_radius"])
    n = samples if samples is not None else auto_samples(radius)
    init = (0.0, 0.0)
    if case == "async":
        lp = Loop(des.mass_kg, des.hardware_damping_n_s_per_m, 1.0, des.period_s)
        x0, v0 = async_initial_state(lp)
        init = (float(x0), float(v0))
    y = _comp.step_response(des, n, initial_state=init)
    out["overshoot"] = finite_or_none(np.max(y)) if radius < 1 else None
    out["law_pole_radius"] = _comp.law_pole_radius(des)
    out["case"] = case
    out["samples"] = n
    return out


def design_report(loop: Loop, zeta: float) -> dict[str, Any]:
    """The ``analyze design`` result for one (scalar) loop as a JSON-ready dict."""
    d = design(loop, zeta)
    b_s = float(d.b_sampled_n_s_per_m)
    omega_n_step = None
    if math.isfinite(b_s):
        at = loop.replace(damping_n_s_per_m=b_s)
        n = auto_samples(float(spectral_radius(at)))
        omega_n_step = finite_or_none(estimate(step_response(at, n)).omega_n_rad_per_s)
    return {
        "omega_c": float(d.omega_c_rad_per_s),
        "b_continuous": float(d.b_continuous_n_s_per_m),
        "b_sampled": finite_or_none(b_s),
        "damping_ratio": finite_or_none(d.damping_ratio),
        "omega_n": finite_or_none(d.omega_n_rad_per_s),
        "frequency_ratio": finite_or_none(d.frequency_ratio),
        "phase_lag_deg_1hz": finite_or_none(d.phase_lag_deg),
        "force_error_1hz": finite_or_none(d.force_error),
        "stiffness_error_1hz": finite_or_none(d.stiffness_error),
        "stable_min_damping": finite_or_none(d.stable_min_damping_n_s_per_m),
        "omega_n_step_estimate": omega_n_step,
        "omega_c_t_over_2pi": float(d.omega_c_t_over_2pi),
        "zeta": zeta,
        "period_s": float(loop.period),
        "mass_kg": float(loop.mass),
        "gradient_n_per_m": float(loop.k),
        "bob_weight_n_per_rad": float(loop.k1),
        "gearing_rad_per_m": float(loop.k2),
        "actuator_lag_s": float(loop.tau),
        "software_damping_n_s_per_m": float(loop.b1),
    }
