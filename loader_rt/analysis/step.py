"""Unit-step responses of the sampled and the all-analog loop, and the paper's
estimates of frequency and damping from them (brief sections 2 and 5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.loop import (
    FloatArray,
    Loop,
    coefficients,
    continuous_matrix,
    plant_coefficients,
)
from loader_rt.errors import ConfigError

Case = Literal["sync", "async"]


@dataclass(frozen=True)
class StepResponse:
    """A step response: ``time_s`` and ``position`` have shape ``loop.shape + (N,)``.

    ``position`` is normalised by the static value ``1 / (K + K1 K2)`` (so
    it settles at 1.0). ``time_s`` is measured from the arrival of the step.
    """

    time_s: FloatArray
    position: FloatArray


def async_initial_state(loop: Loop) -> tuple[FloatArray, FloatArray]:
    """Initial ``(x[0], x'[0])`` of case II (asynchronous step, mean delay ``3T/2``).

    Derivation. In case I the unit force starts at a sampling instant
    ``t = 0``; the sample ``x[0] = 0`` carries no information about it, the
    first sample that does is ``x[1]`` at ``T``, and its feedback is output
    (one iteration later) at ``2T``: a ``2T`` delay from input to feedback.
    A pilot's step arrives at a random instant ``t0`` in ``(-T, 0]`` before the
    next sampling instant; the first sample that sees it is ``x[0]`` and its
    feedback is output at ``T``, so the delay is ``T - t0``, uniformly spread
    over ``[T, 2T)`` with mean ``3T/2`` for ``t0 = -T/2``. Between ``t0`` and the
    sample at 0 the feedback is still the (zero) pre-step value, so the stick
    moves open loop under the unit force for ``T/2``:

        x[0]  = a2(T/2),   x'[0] = a1(T/2)

    with ``a1, a2`` of brief section 2 evaluated over ``h = T/2``. The recursion
    then runs unchanged from ``n = 0`` with ``x[-1] = x'[-1] = delta_e[0] = 0``;
    sample ``n`` is at ``t = (n + 1/2) T`` after the step.
    """
    a1h, a2h, _ = plant_coefficients(loop.mass, loop.b, loop.period / 2.0)
    return a2h, a1h


def step_response(loop: Loop, n_samples: int, *, case: Case = "sync") -> StepResponse:
    """The recursive solution of brief section 2 for a unit step in stick force.

    Parameters
    ----------
    loop
        Parameter sets (any broadcast shape); one vectorised recursion for all.
    n_samples
        Number of samples ``N`` (``x[0] .. x[N-1]``).
    case
        ``"sync"``: case I, the step is generated at a sampling instant (zero
        initial conditions). ``"async"``: case II, see :func:`async_initial_state`.

    Returns
    -------
    StepResponse
        Normalised position at the sampling instants. Unstable loops grow
        without bound (to ``inf``/``nan``); use :func:`~loader_rt.analysis.loop.is_stable`.
    """
    if n_samples < 1:
        raise ConfigError(f"n_samples must be at least 1, got {n_samples}")
    if case not in ("sync", "async"):
        raise ConfigError(f"case must be 'sync' or 'async', got {case!r}")
    c = coefficients(loop)
    m, k, b1, k1 = loop.mass, loop.k, loop.b1, loop.k1
    ma1 = m * c.a1
    shape = loop.shape
    if case == "async":
        x0, v0 = async_initial_state(loop)
        x, v = x0.copy(), v0.copy()
    else:
        x, v = np.zeros(shape), np.zeros(shape)
    xp, vp, de = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    out = np.empty((n_samples, *shape))
    with np.errstate(over="ignore", invalid="ignore"):
        for n in range(n_samples):
            out[n] = x
            de = c.a4 * de + c.a5 * xp
            u = 1.0 - k * xp - b1 * vp - k1 * de
            xp, vp = x, v
            x = x + ma1 * v + c.a2 * u
            v = c.a3 * v + c.a1 * u
        position = np.moveaxis(out, 0, -1) * loop.k_total[..., None]
    offset = 0.5 if case == "async" else 0.0
    time_s = (np.arange(n_samples) + offset) * loop.period[..., None]
    return StepResponse(time_s=time_s, position=position)


def _expm(a: FloatArray) -> FloatArray:
    """Batched matrix exponential (scaling and squaring, Taylor order 18)."""
    norm = np.max(np.sum(np.abs(a), axis=-1), axis=-1)
    with np.errstate(divide="ignore"):
        squarings = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300))) + 1).astype(int)
    scaled = a / (2.0 ** squarings)[..., None, None]
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    result = eye.copy()
    term = eye.copy()
    for i in range(1, 19):
        term = term @ scaled / i
        result = result + term
    for j in range(int(squarings.max(initial=0))):
        todo = (squarings > j)[..., None, None]
        result = np.where(todo, result @ result, result)
    return result


def continuous_step_response(
    loop: Loop, n_samples: int, *, time_step_s: Any = None
) -> StepResponse:
    """Exact unit-step response of the all-analog loop (brief section 1).

    ``m x'' + (b + b1) x' + K x + K1 delta_e = 1`` with the actuator lag
    ``tau delta_e' = K2 x - delta_e`` (or ``delta_e = K2 x`` for ``tau = 0``),
    zero initial state. Evaluated exactly at ``t = n h`` by the transition
    matrix ``exp(A h)`` of the input-augmented system.

    Parameters
    ----------
    loop
        Parameter sets (broadcast shape); ``period_s`` only sets the default step.
    n_samples
        Number of output points.
    time_step_s
        Output spacing ``h`` (broadcasts with the loop); default ``T / 16``.
    """
    if n_samples < 1:
        raise ConfigError(f"n_samples must be at least 1, got {n_samples}")
    h = loop.period / 16.0 if time_step_s is None else np.asarray(time_step_s, dtype=np.float64)
    h = np.broadcast_to(h, loop.shape)
    if not np.all(h > 0):
        raise ConfigError("time_step_s must be positive")
    a, bvec = continuous_matrix(loop)
    aug = np.zeros((*loop.shape, 4, 4))
    aug[..., :3, :3] = a * h[..., None, None]
    aug[..., :3, 3] = bvec * h[..., None]
    trans = _expm(aug)
    phi, gamma = trans[..., :3, :3], trans[..., :3, 3]
    state = np.zeros((*loop.shape, 3))
    out = np.empty((n_samples, *loop.shape))
    for n in range(n_samples):
        out[n] = state[..., 0]
        state = np.einsum("...ij,...j->...i", phi, state) + gamma
    position = np.moveaxis(out, 0, -1) * loop.k_total[..., None]
    time_s = np.arange(n_samples) * h[..., None]
    return StepResponse(time_s=time_s, position=position)


@dataclass(frozen=True)
class StepEstimates:
    """What the paper reads off a step response (brief sections 2 and 5).

    ``overshoot`` is the peak normalised position (1.0 = no overshoot; ``nan``
    where the response does not settle). ``omega_d`` comes from the time
    between the first two peaks, ``zeta`` from their logarithmic decrement
    ``delta = ln(e1 / e2)``, ``zeta = delta / sqrt(4 pi^2 + delta^2)``, and
    ``omega_n = omega_d / sqrt(1 - zeta^2)``. Peaks are located by parabolic
    interpolation through the three samples around each local maximum. When
    there are not two peaks above the final value (no oscillation to read),
    ``omega_d``, ``zeta`` and ``omega_n`` are ``nan``.
    """

    overshoot: FloatArray
    omega_d_rad_per_s: FloatArray
    zeta: FloatArray
    omega_n_rad_per_s: FloatArray
    settled: npt.NDArray[np.bool_]


def estimate(response: StepResponse, *, settle_tolerance: float = 2e-3) -> StepEstimates:
    """Overshoot, damped frequency, damping ratio and natural frequency of a step response.

    Parameters
    ----------
    response
        A (normalised) step response, any batch shape.
    settle_tolerance
        The response counts as settled when its last 5 % stays within this of 1.0.
    """
    y = response.position
    n = y.shape[-1]
    tail = y[..., max(0, n - max(2, n // 20)) :]
    with np.errstate(invalid="ignore", over="ignore"):
        settled = np.all(np.abs(tail - 1.0) < settle_tolerance, axis=-1)
        overshoot = np.where(settled, np.max(y, axis=-1), np.nan)
        e = y - 1.0
        mid = e[..., 1:-1]
        is_peak = (mid > e[..., :-2]) & (mid >= e[..., 2:]) & (mid > 0)
    dt = response.time_s[..., 1] - response.time_s[..., 0] if n > 1 else np.ones(y.shape[:-1])
    idx = np.arange(1, n - 1)
    first = np.argmax(is_peak, axis=-1)
    has1 = np.take_along_axis(is_peak, first[..., None], -1)[..., 0]
    later = is_peak & (idx > (first + 1)[..., None])
    second = np.argmax(later, axis=-1)
    has2 = has1 & np.take_along_axis(later, second[..., None], -1)[..., 0]

    def refine(j: Any) -> tuple[FloatArray, FloatArray]:
        i = j[..., None] + 1  # index into e
        y0 = np.take_along_axis(e, i - 1, -1)[..., 0]
        y1 = np.take_along_axis(e, i, -1)[..., 0]
        y2 = np.take_along_axis(e, i + 1, -1)[..., 0]
        den = y0 - 2.0 * y1 + y2
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
        return (i[..., 0] + d) * dt, y1 - 0.25 * (y0 - y2) * d

    t1, e1 = refine(first)
    t2, e2 = refine(second)
    ok = has2 & settled & (e1 > 0) & (e2 > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        omega_d = np.where(ok, 2.0 * np.pi / (t2 - t1), np.nan)
        delta = np.log(np.where(ok, e1 / np.where(ok, e2, 1.0), np.nan))
        zeta = delta / np.sqrt(4.0 * np.pi**2 + delta**2)
        omega_n = omega_d / np.sqrt(1.0 - zeta**2)
    return StepEstimates(
        overshoot=overshoot.astype(np.float64),
        omega_d_rad_per_s=omega_d.astype(np.float64),
        zeta=zeta.astype(np.float64),
        omega_n_rad_per_s=omega_n.astype(np.float64),
        settled=settled,
    )
