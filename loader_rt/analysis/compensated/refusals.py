"""The refusals: a compensated design is accepted only with every closed-loop pole at a
margin from the unit circle (:func:`check_margin`) and a law that is stable on its own
(:func:`check_law`); each refusal is a one-line ``StabilityError`` naming the cause."""

from __future__ import annotations

import math

import numpy as np

from loader_rt.analysis.compensated.law import DEFAULT_MIN_MARGIN, CompensatedDesign
from loader_rt.analysis.compensated.poles import closed_loop_poles
from loader_rt.analysis.loop import ComplexArray, lag_coefficients
from loader_rt.errors import StabilityError


def law_poles(des: CompensatedDesign) -> ComplexArray:
    """Poles of the law itself (roots of ``den``): its dynamics when the stick does not
    move (held rigidly, at a stop, loader passive)."""
    out: ComplexArray = np.roots([1.0, *des.e]).astype(np.complex128)
    return out


def law_pole_radius(des: CompensatedDesign) -> float:
    """Largest ``|z|`` of the law's own poles (below 1: the law is stable on its own)."""
    return float(np.max(np.abs(law_poles(des))))


def check_law(des: CompensatedDesign) -> None:
    """Refuse a law that is unstable on its own (``StabilityError``, one line): with the
    stick clamped (a stop, a rigid grip) its command would run away to the force limit.
    More hardware damping makes the law gentler (about ``2 b_c`` at ``omega_c T / 2 pi =
    0.2``)."""
    radius = law_pole_radius(des)
    if radius < 1.0:
        return
    raise StabilityError(
        f"compensated law refused at T = {des.period_s:g} s: the law itself is unstable "
        f"(pole at |z| = {radius:.3f}), so a clamped stick or a stop would run the command "
        f"to the force limit; the hardware damping {des.hardware_damping_n_s_per_m:.1f} N s/m "
        f"is outside the range where it is (about 1 to 2 b_c, b_c = "
        f"{des.b_continuous_n_s_per_m:.1f} N s/m: more at slower frames, less at faster)")


def margin_threshold(des: CompensatedDesign, min_margin: float = DEFAULT_MIN_MARGIN) -> float:
    """Largest accepted pole magnitude: ``1 - min_margin``, but never below the placed
    pair's own ``|p|`` or the actuator lag's ``a4 = exp(-T / tau)`` (at short periods the
    continuous poles themselves map close to the unit circle: they are the target)."""
    a4 = float(lag_coefficients(des.period_s, des.actuator_lag_s, des.gearing_rad_per_m)[0])
    return max(1.0 - min_margin, abs(des.target_pole_z) + 1e-9, a4 + 1e-9)


def check_margin(des: CompensatedDesign, min_margin: float = DEFAULT_MIN_MARGIN) -> None:
    """Refuse a design with a pole closer than ``min_margin`` to the unit circle
    (see :func:`margin_threshold`).

    Raises ``StabilityError`` with a one-line message naming the cause.
    """
    poles = closed_loop_poles(des)
    radius = float(np.max(np.abs(poles)))
    limit = margin_threshold(des, min_margin)
    if radius <= limit:
        return
    x = des.omega_c_rad_per_s * des.period_s / (2 * math.pi)
    worst = poles[0]
    if des.actuator_lag_s > 0 and abs(worst.imag) < 1e-9:
        cause = (f"the bob-weight actuator-lag pole (tau = {des.actuator_lag_s:g} s) is not "
                 "placed by the design and ends there")
    else:
        cause = "the frame period is too long for this gradient and mass"
    raise StabilityError(
        f"compensated design refused at T = {des.period_s:g} s, omega_c T / 2 pi = {x:.3f}: "
        f"closed-loop pole at |z| = {radius:.3f} leaves margin {1 - radius:.3f} "
        f"(needs |z| <= {limit:.3f}); {cause} (use a shorter period or gradient mode)")

