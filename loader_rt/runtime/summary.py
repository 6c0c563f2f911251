"""What a run measured: the step-response figures of each axis.

``overshoot`` is the paper's: the peak of position normalised by its static
value ``F / (K + K1 K2)``, read at the feel computer's frame instants (the
samples the recursion of the brief computes). ``overshoot_loader`` is the
same at the loader's sample rate (what the pilot's hand feels between
frames).

``omega_n``/``zeta`` describe the stick mode *identified from the response*
(brief section 5 asks what a step response shows, not what a model says) by
:func:`loader_rt.analysis.identify.identify_stick_mode` (the method is in that
module's docstring): an ARX fit of the legacy loop's own order at the frame rate, of
order 2 at the loader rate (decimated) for the gradient loop; an overdamped response
is reported as ``response = "overdamped"``, never as a fitted oscillation.

All of it is a few small least-squares problems: milliseconds per axis, memory
proportional to the run. ``omega_n_peaks``/``zeta_peaks`` are the paper's own
estimates from the first two peaks (log decrement), only where both peaks stand
clear of the sensor's quantisation (at least two position steps above the final
value); otherwise ``None``. With ``model`` (the analysis toolkit's loop of the
axis), ``omega_n_poles``/``zeta_poles`` give the model's stick mode beside the
identified one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from loader_rt.analysis import Loop, continuous_stick_mode, sampled_stick_mode
from loader_rt.analysis.identify import (
    SIGNIFICANT_SHARE,
    decimation_lag,
    fit_stick_mode,
    identify_stick_mode,
    peak_estimates,
    position_quantum,
)
from loader_rt.analysis.numeric import finite_or_none, median

__all__ = ["SIGNIFICANT_SHARE", "fit_stick_mode", "identify_stick_mode", "step_summary"]

_Array = np.ndarray


def _finite(x: Any) -> float | None:
    return finite_or_none(x, digits=6)


def _model_mode(model: Loop, legacy: bool) -> tuple[float | None, float | None]:
    mode = sampled_stick_mode(model) if legacy else continuous_stick_mode(model)
    return _finite(mode.omega_n_rad_per_s), _finite(mode.zeta)


def step_summary(
    *,
    frame_time_s: Sequence[float] | _Array,
    frame_position_m: Sequence[float] | _Array,
    loader_time_s: Sequence[float] | _Array | None,
    loader_position_m: Sequence[float] | _Array | None,
    t_step_s: float,
    t_end_s: float,
    amplitude_n: float,
    static_gradient_n_per_m: float,
    mass_kg: float,
    window_s: float | None = None,
    legacy_order: int | None = None,
    model: Loop | None = None,
) -> dict[str, Any]:
    """Step-response figures of one axis for the run summary (see module docstring).

    ``model`` (optional): the analysis toolkit's loop of this axis (the sampled loop
    in legacy mode, its continuous counterpart otherwise), for the pole figures.
    """
    x_static = amplitude_n / static_gradient_n_per_m
    omega_c = math.sqrt(static_gradient_n_per_m / mass_kg)
    window = window_s if window_s is not None else 8 * 2 * math.pi / omega_c
    out: dict[str, Any] = {
        "omega_c": round(omega_c, 4),
        "step_n": amplitude_n,
        "step_time_s": round(t_step_s, 6),
        "static_position_m": x_static,
    }
    ft = np.asarray(frame_time_s, dtype=float)
    fx = np.asarray(frame_position_m, dtype=float)
    sel = (ft >= t_step_s - 1e-9) & (ft <= t_end_s)
    y = fx[sel] / x_static
    out["overshoot"] = _finite(np.max(y)) if y.size else None
    out["final_position_normalised"] = _finite(np.mean(y[-max(1, y.size // 10):])) if y.size else None
    if y.size > 4:
        floor = 2.0 * position_quantum(fx[sel]) / abs(x_static)
        wn_peaks, zeta_peaks = peak_estimates(ft[sel], y, floor)
        out["omega_n_peaks"] = None if wn_peaks is None else _finite(wn_peaks)
        out["zeta_peaks"] = None if zeta_peaks is None else _finite(zeta_peaks)
    omega_n = zeta = None
    response: str | None = None
    have_loader = loader_time_s is not None and loader_position_m is not None and len(
        loader_time_s) > 0
    if have_loader:
        lt = np.asarray(loader_time_s, dtype=float)
        lx = np.asarray(loader_position_m, dtype=float)
        full = (lt >= t_step_s - 1e-9) & (lt <= t_end_s)
        out["overshoot_loader"] = _finite(np.max(lx[full] / x_static)) if full.any() else None
    if legacy_order is not None:
        # the sampled loop: identify it at the frame rate, where it is exactly of this order
        fsel = sel & (ft <= t_step_s + window)
        omega_n, zeta, response = identify_stick_mode(ft[fsel], fx[fsel] / x_static,
                                                      order=legacy_order)
    elif have_loader:
        lsel = (lt >= t_step_s - 1e-9) & (lt <= min(t_end_s, t_step_s + window))
        dt = median(np.diff(lt[lsel])) if np.count_nonzero(lsel) > 1 else 0.0
        lag = decimation_lag(omega_c, dt)
        omega_n, zeta, response = identify_stick_mode(lt[lsel], lx[lsel] / x_static,
                                                      order=2, lag=lag)
    else:
        fsel = sel & (ft <= t_step_s + window)
        omega_n, zeta, response = identify_stick_mode(ft[fsel], fx[fsel] / x_static)
    out["response"] = response
    out["omega_n"] = _finite(omega_n) if omega_n is not None else None
    out["zeta"] = _finite(zeta) if zeta is not None else None
    out["frequency_ratio"] = (
        _finite(omega_n / omega_c) if omega_n is not None else None
    )
    if model is not None:
        out["omega_n_poles"], out["zeta_poles"] = _model_mode(model, legacy_order is not None)
    return out
