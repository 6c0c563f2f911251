"""What a run measured: the step-response figures of each axis.

``overshoot`` is the paper's: the peak of position normalised by its static
value ``F / (K + K1 K2)``, read at the feel computer's frame instants (the
samples the recursion of the brief computes). ``overshoot_loader`` is the
same at the loader's sample rate (what the pilot's hand feels between
frames).

``omega_n``/``zeta`` describe the stick mode *identified from the response*
(brief section 5 asks what a step response shows, not what a model says):

- the response is fitted by linear least squares with an autoregressive model
  ``y[k] = sum a_i y[k - i d] + c`` -- exact for a sampled linear loop: order 4
  (5 with an actuator lag) at the frame rate for the legacy loop (the brief's
  recursion, section 2, whose state holds the delayed samples), order 2 for the
  gradient loop at the loader rate, taken every ``d``-th sample so that
  ``omega_c d dt`` is about 0.4 rad (consecutive samples of a 1 kHz response are
  nearly collinear and an ARX fit of them is biased by the sensor quantisation);
- its z-poles map to ``s = ln(z) / (d dt)``; each mode's share of the response
  comes from its residue (least squares of the response on the modes); modes
  with under 5 % of the largest share are fit artefacts of the noise and are
  not candidates;
- the stick mode is then the slowest significant oscillatory pair (the analysis
  toolkit's rule); without one the response is **overdamped**
  (``response = "overdamped"``) and ``omega_n``/``zeta`` are the equivalent
  second-order values of the two real poles with the largest shares (``omega_n = sqrt(p1 p2)``,
  ``zeta = -(p1 + p2) / (2 omega_n) >= 1``, the toolkit's convention for an
  overdamped stick mode) -- never a fitted oscillation that is not there.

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

from loader_rt.analysis import (
    Loop,
    StepResponse,
    continuous_stick_mode,
    estimate,
    sampled_stick_mode,
)

#: Modes with a smaller share of the response than this (relative to the
#: largest) are artefacts of the fit, not modes of the loop.
SIGNIFICANT_SHARE = 0.05

#: Target ``omega_c d dt`` of the decimated fit at the loader rate [rad].
_DECIMATED_STEP_RAD = 0.4

_Array = np.ndarray


def _median(a: _Array) -> float:
    """``np.median`` of a 1-D array (same floats), without its first-call import of
    ``numpy.ma`` (about 8 ms: a fifth of a short simulated run)."""
    n = a.size
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    part = np.partition(a, (h - 1, h))
    return float((part[h - 1] + part[h]) / 2.0)


def _arx_poles(v: _Array, order: int, lag: int) -> _Array | None:
    """z-poles (per ``lag`` samples) of the least-squares ARX fit of ``v``."""
    rows = v.size - order * lag
    if rows < 2 * order + 2:
        return None
    cols = [v[(order - i - 1) * lag: (order - i - 1) * lag + rows] for i in range(order)]
    a = np.column_stack([*cols, np.ones(rows)])
    coef, *_ = np.linalg.lstsq(a, v[order * lag:], rcond=None)
    if not np.all(np.isfinite(coef)):
        return None
    return np.roots(np.concatenate([[1.0], -coef[:order]]))


def _shares(v: _Array, poles: _Array, lag: int) -> _Array:
    """Each pole's share of ``v`` (sum over the window of ``|residue z^k|``)."""
    k = np.arange(v.size) / lag
    basis = np.column_stack([np.ones(v.size),
                             *(poles.astype(complex)[None, :] ** k[:, None]).T])
    res, *_ = np.linalg.lstsq(basis.astype(complex), v.astype(complex), rcond=None)
    q = np.abs(poles) ** (1.0 / lag)  # per-sample decay
    with np.errstate(divide="ignore", invalid="ignore"):
        total = np.where(q < 1.0, (1.0 - q**v.size) / (1.0 - q), float(v.size))
    shares: _Array = np.abs(res[1:]) * total
    return shares


def identify_stick_mode(
    time_s: Sequence[float] | _Array, y: Sequence[float] | _Array, *, order: int = 2,
    lag: int = 1,
) -> tuple[float, float, str] | tuple[None, None, str | None]:
    """``(omega_n, zeta, response)`` of the stick mode of a uniformly sampled step
    response ``y`` (any scale); ``(None, None, None)`` if none is found.

    ``response`` is ``"oscillatory"`` or ``"overdamped"`` (see the module docstring
    for the method; an overdamped response without two identifiable real poles gives
    ``(None, None, "overdamped")``). ``lag`` takes every ``lag``-th sample into each
    equation.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(y, dtype=float)
    if v.size < 3 * order * lag + 2:
        return None, None, None
    dt = _median(np.diff(t)) * lag
    if not dt > 0:
        return None, None, None
    poles = _arx_poles(v, order, lag)
    if poles is None or np.any(np.abs(poles) >= 1.0):
        return None, None, None
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(poles.astype(complex)) / dt
    share = _shares(v, poles, lag)
    nyquist = math.pi / dt
    mag = np.abs(s)
    ok = (np.abs(poles) > 1e-9) & (np.abs(s.imag) < 0.999 * nyquist) & np.isfinite(mag)
    if not np.any(ok):
        return None, None, None
    significant = ok & (share >= SIGNIFICANT_SHARE * np.max(np.where(ok, share, 0.0)))
    scale = np.maximum(mag, 1.0)
    oscillatory = significant & (s.imag > 1e-9 * scale)
    if np.any(oscillatory):
        i = int(np.argmin(np.where(oscillatory, mag, np.inf)))
        wn = float(mag[i])
        return wn, float(-s[i].real / wn), "oscillatory"
    # overdamped: the two real poles that carry most of the response (the faster
    # one of an overdamped pair carries little, so no significance cut here)
    real = ok & (np.abs(s.imag) <= 1e-9 * scale)
    if np.count_nonzero(real) < 2:
        return None, None, "overdamped"
    top = np.argsort(np.where(real, share, -1.0))[::-1][:2]
    p1, p2 = float(s[top[0]].real), float(s[top[1]].real)
    wn = math.sqrt(p1 * p2)
    return wn, -(p1 + p2) / (2.0 * wn), "overdamped"


def fit_stick_mode(
    time_s: Sequence[float] | _Array, y: Sequence[float] | _Array, *, order: int = 2
) -> tuple[float, float] | tuple[None, None]:
    """``(omega_n, zeta)`` of :func:`identify_stick_mode` (consecutive samples)."""
    wn, zeta, _ = identify_stick_mode(time_s, y, order=order)
    if wn is None or zeta is None:
        return None, None
    return wn, zeta


def _finite(x: Any) -> float | None:
    value = float(x)
    return round(value, 6) if math.isfinite(value) else None


def _quantum(x: _Array) -> float:
    """The sensor's position step: the smallest non-zero change between samples."""
    d = np.abs(np.diff(x))
    d = d[d > 0]
    return float(d.min()) if d.size else 0.0


def _peak_estimates(time_s: _Array, y: _Array, floor: float) -> tuple[float | None, float | None]:
    """The paper's two-peak estimates, where both peaks clear ``floor`` (normalised)."""
    clean = np.where(np.abs(y - 1.0) <= floor, 1.0, y)
    est = estimate(StepResponse(time_s=time_s - time_s[0], position=clean))
    wn, zeta = float(est.omega_n_rad_per_s), float(est.zeta)
    dt = _median(np.diff(time_s))
    if not (math.isfinite(wn) and math.isfinite(zeta)) or not 0.0 < zeta < 1.0:
        return None, None
    if wn * math.sqrt(1.0 - zeta**2) >= math.pi / dt:
        return None, None
    return _finite(wn), _finite(zeta)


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
        floor = 2.0 * _quantum(fx[sel]) / abs(x_static)
        out["omega_n_peaks"], out["zeta_peaks"] = _peak_estimates(ft[sel], y, floor)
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
        dt = _median(np.diff(lt[lsel])) if np.count_nonzero(lsel) > 1 else 0.0
        lag = max(1, round(_DECIMATED_STEP_RAD / (omega_c * dt))) if dt > 0 else 1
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
