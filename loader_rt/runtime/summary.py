"""What a run measured: the step-response figures of each axis.

``overshoot`` is the paper's: the peak of position normalised by its static
value ``F / (K + K1 K2)``, read at the feel computer's frame instants (the
samples the recursion of the brief computes). ``overshoot_loader`` is the
same at the loader's sample rate (what the pilot's hand feels between
frames). ``omega_n``/``zeta`` are identified from the loader-rate response by
a least-squares second-order fit (the sampled step response of a
second-order system obeys ``y[k+2] = a1 y[k+1] + a2 y[k] + c`` exactly; its
roots give ``s = ln(z) / dt``); ``omega_n_peaks``/``zeta_peaks`` are the
paper's own estimates from the first two peaks (log decrement), where the
response has two resolvable peaks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from loader_rt.analysis import StepResponse, estimate


def fit_second_order(
    time_s: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray
) -> tuple[float, float] | tuple[None, None]:
    """``(omega_n, zeta)`` of the best second-order fit to a uniformly sampled
    step response ``y`` (any scale); ``(None, None)`` if it is not oscillatory
    or too short."""
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(y, dtype=float)
    if v.size < 8:
        return None, None
    dt = float(np.median(np.diff(t)))
    a = np.column_stack([v[1:-1], v[:-2], np.ones(v.size - 2)])
    coef, *_ = np.linalg.lstsq(a, v[2:], rcond=None)
    roots = np.roots([1.0, -coef[0], -coef[1]])
    # unstable, or a real pole on the negative axis (no continuous equivalent)
    if np.any(np.abs(roots) >= 1.0) or np.any((np.abs(roots.imag) < 1e-12) & (roots.real <= 0)):
        return None, None
    s = np.log(roots.astype(complex)) / dt
    omega_n = float(np.sqrt(abs(s[0] * s[1])))
    zeta = float(-(s[0] + s[1]).real / (2 * omega_n))
    return omega_n, zeta


def _finite(x: Any) -> float | None:
    value = float(x)
    return round(value, 6) if math.isfinite(value) else None


def step_summary(
    *,
    frame_time_s: Sequence[float],
    frame_position_m: Sequence[float],
    loader_time_s: Sequence[float] | None,
    loader_position_m: Sequence[float] | None,
    t_step_s: float,
    t_end_s: float,
    amplitude_n: float,
    static_gradient_n_per_m: float,
    mass_kg: float,
    window_s: float | None = None,
) -> dict[str, Any]:
    """Step-response figures of one axis for the run summary (see module docstring)."""
    x_static = amplitude_n / static_gradient_n_per_m
    omega_c = math.sqrt(static_gradient_n_per_m / mass_kg)
    window = window_s if window_s is not None else 8 * 2 * math.pi / omega_c
    out: dict[str, Any] = {
        "omega_c": round(omega_c, 4),
        "step_n": amplitude_n,
        "step_time_s": round(t_step_s, 6),
        "static_position_m": x_static,
    }
    ft = np.asarray(frame_time_s)
    fx = np.asarray(frame_position_m)
    sel = (ft >= t_step_s - 1e-9) & (ft <= t_end_s)
    y = fx[sel] / x_static
    out["overshoot"] = _finite(np.max(y)) if y.size else None
    out["final_position_normalised"] = _finite(np.mean(y[-max(1, y.size // 10):])) if y.size else None
    if y.size > 4:
        est = estimate(StepResponse(time_s=ft[sel] - ft[sel][0], position=y))
        out["omega_n_peaks"] = _finite(est.omega_n_rad_per_s)
        out["zeta_peaks"] = _finite(est.zeta)
    omega_n = zeta = None
    if loader_time_s is not None and loader_position_m is not None and len(loader_time_s):
        lt = np.asarray(loader_time_s)
        lx = np.asarray(loader_position_m)
        lsel = (lt >= t_step_s - 1e-9) & (lt <= min(t_end_s, t_step_s + window))
        ly = lx[lsel] / x_static
        full = (lt >= t_step_s - 1e-9) & (lt <= t_end_s)
        out["overshoot_loader"] = _finite(np.max(lx[full] / x_static)) if full.any() else None
        omega_n, zeta = fit_second_order(lt[lsel], ly)
    else:
        fsel = sel & (ft <= t_step_s + window)
        omega_n, zeta = fit_second_order(ft[fsel], fx[fsel] / x_static)
    out["omega_n"] = _finite(omega_n) if omega_n is not None else None
    out["zeta"] = _finite(zeta) if zeta is not None else None
    out["frequency_ratio"] = (
        _finite(omega_n / omega_c) if omega_n is not None else None
    )
    return out
