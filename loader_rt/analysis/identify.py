"""System identification: the stick mode a sampled step response shows (brief section 5
asks what a step response shows, not what a model says). One place for every fit: the
run summary (``loader_rt.runtime.summary``), the compensated mode's pair and the tests.

The method (:func:`identify_stick_mode`):

- the response is fitted by linear least squares with an autoregressive model
  ``y[k] = sum a_i y[k - i d] + c`` (:func:`arx_poles`) -- exact for a sampled linear
  loop of that order: :func:`sampled_loop_order` at the frame rate for the legacy loop
  (the brief's recursion, section 2, whose state holds the delayed samples),
  :func:`characteristic_order` for the compensated loop, order 2 for the gradient loop at
  the loader rate, taken every ``d``-th sample (:func:`decimation_lag`) so that
  ``omega_c d dt`` is about 0.4 rad (consecutive samples of a 1 kHz response are nearly
  collinear and an ARX fit of them is biased by the sensor quantisation);
- its z-poles map to ``s = ln(z) / (d dt)``; each mode's share of the response comes
  from its residue (:func:`mode_shares`: least squares of the response on the modes);
  modes with under 5 % of the largest share are fit artefacts of the noise and are not
  candidates;
- the stick mode is then the slowest significant oscillatory pair (the analysis
  toolkit's rule); without one the response is **overdamped** and ``omega_n``/``zeta``
  are the equivalent second-order values of the two real poles with the largest shares
  (``omega_n = sqrt(p1 p2)``, ``zeta = -(p1 + p2) / (2 omega_n) >= 1``, the toolkit's
  convention for an overdamped stick mode) -- never a fitted oscillation that is not
  there.

:func:`fit_pair` is the compensated loop's variant (the run summary's fall-back: it
fits the pair through the plant, :mod:`loader_rt.analysis.compensated.identified`,
far better conditioned): the root nearest the designed pair
(under mismatch the generic rule can pick a damped pair made of the deadbeat and lag
poles). :func:`peak_estimates` are the paper's own estimates from the first two peaks.
All of it is a few small least-squares problems: milliseconds per response.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.loop import STATE_SIZE
from loader_rt.analysis.numeric import median
from loader_rt.analysis.step import StepResponse, estimate
from loader_rt.errors import AnalysisError

#: Modes with a smaller share of the response than this (relative to the
#: largest) are artefacts of the fit, not modes of the loop.
SIGNIFICANT_SHARE = 0.05

#: Target ``omega_c d dt`` of the decimated fit at the loader rate [rad].
DECIMATED_STEP_RAD = 0.4

_Array = npt.NDArray[np.float64]
_Samples = Sequence[float] | _Array
_Roots = npt.NDArray[np.inexact[Any]]
"""Roots from ``np.roots``: real (float) when every root is real, else complex."""


@dataclass(frozen=True)
class StickMode:
    """Dominant mode of a loop (scalars): natural frequency, damping ratio, the
    spectral radius of all its poles and the s-plane pole itself."""

    omega_n_rad_per_s: float
    zeta: float
    spectral_radius: float
    pole_s: complex = complex("nan")


def mode_of(pole: complex, radius: float) -> StickMode:
    """The :class:`StickMode` of an s-plane ``pole`` (upper half) with ``radius``."""
    wn = abs(pole)
    return StickMode(wn, -pole.real / wn if wn > 0 else math.nan, radius, pole)


def sampled_loop_order(actuator_lag_s: float) -> int:
    """ARX order at which the legacy sampled loop's frame-rate step response is exact:
    its state ``[x[n], x'[n], x[n-1], x'[n-1], delta_e[n]]`` (brief section 2), less
    ``delta_e`` without an actuator lag."""
    return STATE_SIZE if actuator_lag_s > 0 else STATE_SIZE - 1


class DesignedLoop(Protocol):
    """What identification needs of a compensated design
    (:class:`~loader_rt.analysis.compensated.CompensatedDesign`)."""

    @property
    def order(self) -> int: ...
    @property
    def actuator_lag_s(self) -> float: ...
    @property
    def sample_delay_s(self) -> float: ...
    @property
    def period_s(self) -> float: ...
    @property
    def target_pole_z(self) -> complex: ...


def characteristic_order(des: DesignedLoop) -> int:
    """Degree of the closed-loop characteristic polynomial: the ARX order at which a
    frame-rate step response of this loop is exact (``order + 2``, + 1 with lag)."""
    return (des.order + 2 + (1 if des.actuator_lag_s > 0 else 0)
            + (1 if des.sample_delay_s > 0 else 0))


def decimation_lag(omega_c_rad_per_s: float, sample_step_s: float) -> int:
    """Every how many samples an order-2 fit takes its equations so that
    ``omega_c d dt`` is about :data:`DECIMATED_STEP_RAD` (1 without a sample step)."""
    if not sample_step_s > 0:
        return 1
    return max(1, round(DECIMATED_STEP_RAD / (omega_c_rad_per_s * sample_step_s)))


def arx_poles(v: _Array, order: int, lag: int = 1) -> _Roots | None:
    """z-poles (per ``lag`` samples) of the least-squares ARX fit
    ``v[k] = sum a_i v[k - i lag] + c``; None with too few samples or a non-finite fit."""
    rows = v.size - order * lag
    if rows < 2 * order + 2:
        return None
    cols = [v[(order - i - 1) * lag: (order - i - 1) * lag + rows] for i in range(order)]
    a = np.column_stack([*cols, np.ones(rows)])
    coef, *_ = np.linalg.lstsq(a, v[order * lag:], rcond=None)
    if not np.all(np.isfinite(coef)):
        return None
    roots: _Roots = np.roots(np.concatenate([[1.0], -coef[:order]]))
    return roots


def mode_shares(v: _Array, poles: _Roots, lag: int) -> _Array:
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
    time_s: _Samples, y: _Samples, *, order: int = 2, lag: int = 1,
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
    dt = median(np.diff(t)) * lag
    if not dt > 0:
        return None, None, None
    poles = arx_poles(v, order, lag)
    if poles is None or np.any(np.abs(poles) >= 1.0):
        return None, None, None
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(poles.astype(complex)) / dt
    share = mode_shares(v, poles, lag)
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
    time_s: _Samples, y: _Samples, *, order: int = 2
) -> tuple[float, float] | tuple[None, None]:
    """``(omega_n, zeta)`` of :func:`identify_stick_mode` (consecutive samples)."""
    wn, zeta, _ = identify_stick_mode(time_s, y, order=order)
    if wn is None or zeta is None:
        return None, None
    return wn, zeta


def fit_pair(y: _Samples, des: DesignedLoop) -> StickMode:
    """Identify the designed pair from a frame-rate step response ``y`` (any scale,
    samples ``T`` apart, starting at the step): least-squares ARX fit
    ``y[k] = sum a_i y[k-i] + c`` of :func:`characteristic_order`, then the root nearest
    the designed pair (under mismatch the generic 'slowest oscillatory pair' rule can pick
    a damped pair made of the deadbeat and lag poles, see
    :func:`~loader_rt.analysis.compensated.stick_mode`).
    Spectral radius of the fitted roots in ``spectral_radius``."""
    v = np.asarray(y, dtype=np.float64)
    order = characteristic_order(des)
    if v.size < 3 * order + 2:
        raise AnalysisError(f"need at least {3 * order + 2} samples to fit order {order}")
    roots = arx_poles(v, order)
    if roots is None:
        raise AnalysisError(f"the order-{order} fit of the response is not finite")
    radius = float(np.max(np.abs(roots)))
    target = des.target_pole_z
    upper = roots[roots.imag >= 0]
    z = complex(upper[np.argmin(np.abs(upper - target))])
    if abs(z) < 1e-12:
        return StickMode(math.nan, math.nan, radius)
    return mode_of(complex(np.log(z) / des.period_s), radius)


def position_quantum(x: _Array) -> float:
    """The sensor's position step: the smallest non-zero change between samples."""
    d = np.abs(np.diff(x))
    d = d[d > 0]
    return float(d.min()) if d.size else 0.0


def peak_estimates(time_s: _Array, y: _Array, floor: float) -> tuple[float | None, float | None]:
    """The paper's two-peak estimates (log decrement) of a normalised step response,
    where both peaks clear ``floor`` (normalised); ``(None, None)`` otherwise or when the
    estimate is not an underdamped mode below the Nyquist frequency."""
    clean = np.where(np.abs(y - 1.0) <= floor, 1.0, y)
    est = estimate(StepResponse(time_s=time_s - time_s[0], position=clean))
    wn, zeta = float(est.omega_n_rad_per_s), float(est.zeta)
    dt = median(np.diff(time_s))
    if not (math.isfinite(wn) and math.isfinite(zeta)) or not 0.0 < zeta < 1.0:
        return None, None
    if wn * math.sqrt(1.0 - zeta**2) >= math.pi / dt:
        return None, None
    return wn, zeta
