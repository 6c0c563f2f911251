"""The plant a compensated run's step response shows, and the stick mode it gives.

The compensated law is the feel computer's own (known exactly); what a run can get
wrong is the plant under it: the stick's mass and hardware damping. So the pair a
run shows is identified grey-box: ``m`` and ``b`` are fitted by least squares to the
frame-rate step response through the design's own sampled-data recursion
(:func:`~loader_rt.analysis.compensated.response.step_response` with the plant
mismatched), and the pair is that loop's, followed from the designed pair by
continuation to the fitted plant (:func:`~loader_rt.analysis.compensated.poles.
tracked_mode`: under a large mismatch another root can come nearer the designed pole).

Two parameters against tens of samples: the fit is well posed where a free ARX fit of
the loop's full characteristic order (:func:`~loader_rt.analysis.identify.fit_pair`)
is not. The pair decays by ``|z| = 0.4`` a frame at T = 1/32 s, so the response is
spent in about eight frames, and 1e-4 of measurement noise moves the ARX pair by
about 2 % but this fit's by about 0.05 % (``tests/test_compensated_identified.py``).

The method: Levenberg-Marquardt on ``(ln m, ln b)`` (a physical plant throughout),
started from the best of a coarse grid around the design's values, the Jacobian by
forward differences (each residual is one recursion of the samples, so a fit is a
few hundred of them: milliseconds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.compensated.law import CompensatedDesign
from loader_rt.analysis.compensated.poles import tracked_mode
from loader_rt.analysis.compensated.response import step_response
from loader_rt.analysis.identify import StickMode
from loader_rt.analysis.loop import Loop
from loader_rt.analysis.step import async_initial_state
from loader_rt.errors import AnalysisError

__all__ = ["PlantFit", "fit_plant", "model_response"]

_Array = npt.NDArray[np.float64]

MAX_ITERATIONS = 200
"""Levenberg-Marquardt steps before the fit is declared not converged."""

MAX_RMS = 5e-3
"""The largest RMS residual (of the static deflection) a fit may leave and still be this
loop's: a quantised sensor leaves about 1e-4 (10 um on a 11-mm step), the legacy law
fitted as this one 2e-2."""

PLANT_RANGE = 20.0
"""The fitted mass stays within this factor of the design's, the damping within its
square: beyond, the response is not this loop's."""

START_MASS_FACTORS = (0.6, 0.8, 1.0, 1.25, 1.6)
START_DAMPING_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
"""The grid (relative to the design's mass and damping) the fit starts from its best of."""

_REL_STEP = 1e-7
"""Forward-difference step of the Jacobian, relative to each parameter's scale."""


@dataclass(frozen=True)
class PlantFit:
    """The plant a step response shows under the compensated law."""

    mass_kg: float
    damping_n_s_per_m: float
    mode: StickMode
    """The closed-loop pair of the design on this plant (the root nearest the design's)."""
    rms: float
    """RMS residual of the fit, in units of the static deflection."""


def model_response(des: CompensatedDesign, n_samples: int, mass_kg: float,
                   damping_n_s_per_m: float, *, asynchronous: bool = False) -> _Array:
    """The normalised step response of ``des`` on a plant of this mass and damping: case
    I (the step at a frame instant), or case II (``asynchronous``: half a frame before
    one, the stick moving open loop until the first sample; see
    :func:`~loader_rt.analysis.step.async_initial_state`)."""
    init = (0.0, 0.0)
    if asynchronous:  # (the gradient plays no part in the open-loop half frame)
        x0, v0 = async_initial_state(Loop(mass_kg, damping_n_s_per_m, 1.0, des.period_s))
        init = (float(x0), float(v0))
    return step_response(des, n_samples, mass_kg=mass_kg, damping_n_s_per_m=damping_n_s_per_m,
                         initial_state=init)


def fit_plant(y: Sequence[float] | _Array, des: CompensatedDesign, *,
              asynchronous: bool = False) -> PlantFit:
    """Fit the plant's mass and damping to a frame-rate step response ``y`` (normalised
    by the static deflection, samples ``T`` apart from the first one after the step;
    module docstring). ``AnalysisError`` if the fit does not converge, or leaves more
    than :data:`MAX_RMS` unexplained (another law, a saturated or stopped stick).

    The model takes the samples at the frame instants (the simulated clock's); on a
    real clock the state's age is not in it, and shows in the fitted mass (``run``
    prints the plant on the simulated clock only)."""
    v = np.asarray(y, dtype=np.float64)
    if v.size < 8 or not np.all(np.isfinite(v)):
        raise AnalysisError(f"need at least 8 finite samples to fit the plant, got {v.size}")
    m0, b0 = des.mass_kg, max(des.hardware_damping_n_s_per_m,
                              0.05 * math.sqrt(des.k_effective_n_per_m * des.mass_kg))

    lo = np.array([math.log(m0 / PLANT_RANGE), math.log(b0 / PLANT_RANGE ** 2)])
    hi = np.array([math.log(m0 * PLANT_RANGE), math.log(b0 * PLANT_RANGE ** 2)])

    def residual(p: _Array) -> _Array:
        q = np.clip(p, lo, hi)  # (a response the loop cannot explain runs off: held here)
        with np.errstate(over="ignore", invalid="ignore"):
            r = model_response(des, v.size, math.exp(q[0]), math.exp(q[1]),
                               asynchronous=asynchronous) - v
        return r

    def sq(r: _Array) -> float:
        with np.errstate(over="ignore", invalid="ignore"):
            c = float(r @ r)
        return c if math.isfinite(c) else math.inf

    # the start: the best of a coarse grid around the design (a loop far off the design
    # is lightly damped or unstable, where a local method started at the design strays)
    grid = [np.array([math.log(m0 * fm), math.log(b0 * fb)])
            for fm in START_MASS_FACTORS for fb in START_DAMPING_FACTORS]
    p = min(grid, key=lambda q: sq(residual(q)))
    r = residual(p)
    cost = sq(r)
    lam = 1e-3
    for _ in range(MAX_ITERATIONS):
        jac = np.column_stack([(residual(p + h) - r) / _REL_STEP
                               for h in np.eye(2) * _REL_STEP])
        with np.errstate(over="ignore", invalid="ignore"):
            jtj, g = jac.T @ jac, jac.T @ r
        if not (np.all(np.isfinite(jtj)) and np.all(np.isfinite(g))):
            raise AnalysisError("the plant fit left every stable plant (the response "
                                "grows: an unstable loop)")
        improved = done = False
        while lam < 1e12:
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -g)
            trial = np.clip(p + step, lo, hi)
            r_t = residual(trial)
            cost_t = sq(r_t)
            if cost_t <= cost:
                p, r, lam, improved = trial, r_t, max(lam / 3.0, 1e-9), True
                done = cost - cost_t <= 1e-14 * max(cost, 1e-30) or \
                    float(np.max(np.abs(step))) < 1e-10
                cost = cost_t
                break
            lam *= 4.0
        if not improved or done:
            break
    else:
        raise AnalysisError(f"the plant fit did not converge in {MAX_ITERATIONS} steps")
    mass, damping = math.exp(p[0]), math.exp(p[1])
    if not math.isfinite(cost):
        raise AnalysisError(f"the plant fit found no physical plant (m = {mass:.4g} kg, "
                            f"b = {damping:.4g} N s/m)")
    rms = math.sqrt(cost / v.size)
    if rms > MAX_RMS:
        raise AnalysisError(f"the response is not this loop's (the best plant leaves "
                            f"{rms:.2g} of the static deflection RMS, above {MAX_RMS:g}: "
                            "another law, a saturated or stopped stick)")
    mode = tracked_mode(des, mass_factor=mass / des.mass_kg, damping_n_s_per_m=damping)
    return PlantFit(mass, damping, mode, rms)
