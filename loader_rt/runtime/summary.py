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

from loader_rt.analysis import StepResponse, estimate, stick_mode_from_s


def fit_stick_mode(
    time_s: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, *, order: int = 2
) -> tuple[float, float] | tuple[None, None]:
    """``(omega_n, zeta)`` of the stick mode identified from a uniformly sampled
    step response ``y`` (any scale); ``(None, None)`` if none is found.

    A least-squares ARX fit ``y[k] = sum a_i y[k-i] + c`` of ``order`` (2 for a
    continuous second-order loop; 4, or 5 with an actuator lag, for the sampled
    legacy loop whose state holds the delayed samples) gives z-poles, mapped by
    ``s = ln(z) / dt``; the stick mode is chosen among them with the analysis
    toolkit's rule (slowest oscillatory pair below the Nyquist frequency).
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(y, dtype=float)
    if v.size < 3 * order + 2:
        return None, None
    dt = float(np.median(np.diff(t)))
    cols = [v[order - i - 1 : v.size - i - 1] for i in range(order)]
    a = np.column_stack([*cols, np.ones(v.size - order)])
    coef, *_ = np.linalg.lstsq(a, v[order:], rcond=None)
    roots = np.roots(np.concatenate([[1.0], -coef[:order]]))
    if np.any(np.abs(roots) >= 1.0):
        return None, None
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(roots.astype(complex)) / dt
    mode = stick_mode_from_s(s[None, :], nyquist_rad_per_s=math.pi / dt)
    omega_n = float(mode.omega_n_rad_per_s[0])
    zeta = float(mode.zeta[0])
    if not (math.isfinite(omega_n) and math.isfinite(zeta)):
        return None, None
    return omega_n, zeta


def _second_order_step(t: np.ndarray, omega_n: np.ndarray, zeta: np.ndarray) -> np.ndarray:
    """Unit step response of ``omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)``
    (any ``zeta`` but exactly 1; broadcasts), from its two poles."""
    root = np.sqrt((zeta**2 - 1.0).astype(complex))
    s1 = omega_n * (-zeta + root)
    s2 = omega_n * (-zeta - root)
    y = 1.0 - (s2[..., None] * np.exp(s1[..., None] * t) - s1[..., None] * np.exp(s2[..., None] * t)) / (
        s2 - s1
    )[..., None]
    return np.asarray(y.real)


def fit_step_response(
    time_s: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    *,
    omega_guess: float,
) -> tuple[float, float] | tuple[None, None]:
    """``(omega_n, zeta)`` of the second-order step response closest (least
    squares) to the normalised response ``y`` starting at rest at ``time_s[0]``.

    A direct fit of the response itself, robust to sensor quantisation at high
    sample rates (where an ARX fit of nearly collinear samples is biased):
    a grid over ``omega_n`` in [0.2, 3] x ``omega_guess`` and ``zeta`` in
    [0.02, 3], refined three times around the best point.
    """
    v = np.asarray(y, dtype=float)
    if v.size < 8:
        return None, None
    t = np.asarray(time_s, dtype=float) - float(np.asarray(time_s)[0])
    w_lo, w_hi, z_lo, z_hi = 0.2 * omega_guess, 3.0 * omega_guess, 0.02, 3.0
    best = (math.nan, math.nan)
    for _ in range(4):
        w = np.linspace(w_lo, w_hi, 41)
        z = np.linspace(z_lo, z_hi, 41)
        z = np.where(np.abs(z - 1.0) < 1e-6, 1.0 + 1e-6, z)
        ww, zz = np.meshgrid(w, z, indexing="ij")
        model = _second_order_step(t, ww, zz)
        err = np.sum((model - v) ** 2, axis=-1)
        i, j = np.unravel_index(int(np.argmin(err)), err.shape)
        best = (float(w[i]), float(z[j]))
        dw, dz = (w_hi - w_lo) / 40 * 2, (z_hi - z_lo) / 40 * 2
        w_lo, w_hi = max(1e-6, best[0] - dw), best[0] + dw
        z_lo, z_hi = max(1e-4, best[1] - dz), best[1] + dz
    return best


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
    legacy_order: int | None = None,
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
    if legacy_order is not None:
        # the sampled loop: identify it at the frame rate, where it is exactly of this order
        fsel = sel & (ft <= t_step_s + window)
        omega_n, zeta = fit_stick_mode(ft[fsel], fx[fsel] / x_static, order=legacy_order)
        if loader_time_s is not None and loader_position_m is not None and len(loader_time_s):
            lt = np.asarray(loader_time_s)
            full = (lt >= t_step_s - 1e-9) & (lt <= t_end_s)
            lx = np.asarray(loader_position_m)
            out["overshoot_loader"] = _finite(np.max(lx[full] / x_static)) if full.any() else None
    elif loader_time_s is not None and loader_position_m is not None and len(loader_time_s):
        lt = np.asarray(loader_time_s)
        lx = np.asarray(loader_position_m)
        lsel = (lt >= t_step_s - 1e-9) & (lt <= min(t_end_s, t_step_s + window))
        ly = lx[lsel] / x_static
        full = (lt >= t_step_s - 1e-9) & (lt <= t_end_s)
        out["overshoot_loader"] = _finite(np.max(lx[full] / x_static)) if full.any() else None
        omega_n, zeta = fit_step_response(lt[lsel], ly, omega_guess=omega_c)
    else:
        fsel = sel & (ft <= t_step_s + window)
        omega_n, zeta = fit_stick_mode(ft[fsel], fx[fsel] / x_static)
    out["omega_n"] = _finite(omega_n) if omega_n is not None else None
    out["zeta"] = _finite(zeta) if zeta is not None else None
    out["frequency_ratio"] = (
        _finite(omega_n / omega_c) if omega_n is not None else None
    )
    return out
