"""Closed-loop poles and the stick mode of a compensated design, on the modelled or a
mismatched plant (``mass_kg``, ``damping_n_s_per_m``) and under a fade ``gain``."""

from __future__ import annotations

import math

import numpy as np

from loader_rt.analysis.compensated.law import CompensatedDesign, characteristic
from loader_rt.analysis.identify import StickMode, mode_of
from loader_rt.analysis.loop import ComplexArray, stick_mode_from_s, z_to_s

_poly = np.polynomial.polynomial


def closed_loop_poles(
    des: CompensatedDesign, *, mass_kg: float | None = None,
    damping_n_s_per_m: float | None = None, gain: float = 1.0,
) -> ComplexArray:
    """Every closed-loop z-pole of the design on a (possibly mismatched) plant.

    The deadbeat poles come out exactly at 0 (the vanishing low coefficients are
    stripped before the roots are taken, so they are not smeared by rounding).
    """
    c = characteristic(des.theta, des.order, des.plant(mass_kg, damping_n_s_per_m), gain)
    c = np.real_if_close(c).astype(float)
    scale = np.max(np.abs(c))
    zeros = 0
    while zeros < len(c) - 1 and abs(c[zeros]) < 1e-11 * scale:
        zeros += 1
    roots = _poly.polyroots(c[zeros:]) if len(c) - zeros > 1 else np.array([])
    out: ComplexArray = np.concatenate([roots.astype(np.complex128),
                                        np.zeros(zeros, dtype=np.complex128)])
    return out[np.argsort(-np.abs(out), kind="stable")]



def stick_mode(des: CompensatedDesign, *, mass_kg: float | None = None,
               damping_n_s_per_m: float | None = None, gain: float = 1.0,
               near_s: complex | None = None) -> StickMode:
    """The stick mode and the spectral radius of a (possibly mismatched) loop.

    Without ``near_s``: the slowest oscillatory pair (the rule of
    :func:`~loader_rt.analysis.loop.stick_mode_from_s`). With ``near_s``: the upper-half
    s-plane pole nearest to it, which is how :func:`tracked_mode` follows the designed
    pair by continuation. (Under mismatch the deadbeat poles can split into a new,
    well-damped and slower pair that the generic rule would take for the stick.)
    """
    poles = closed_loop_poles(des, mass_kg=mass_kg, damping_n_s_per_m=damping_n_s_per_m,
                              gain=gain)
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = z_to_s(poles, des.period_s)
    if near_s is not None:
        cand = s[np.isfinite(s) & (s.imag >= 0)]
        if cand.size == 0:
            return StickMode(math.nan, math.nan, radius)
        return mode_of(complex(cand[np.argmin(np.abs(cand - near_s))]), radius)
    mode = stick_mode_from_s(s, nyquist_rad_per_s=math.pi / des.period_s)
    return StickMode(float(mode.omega_n_rad_per_s), float(mode.zeta), radius,
                     complex(mode.pole_s))


def target_s(des: CompensatedDesign) -> complex:
    """The designed pair in the s plane (upper half)."""
    return complex(np.log(des.target_pole_z) / des.period_s)


def tracked_mode(des: CompensatedDesign, *, mass_factor: float = 1.0,
                 damping_factor: float = 1.0, steps: int = 40,
                 damping_n_s_per_m: float | None = None) -> StickMode:
    """The designed pair followed by continuation from the nominal plant to the
    mismatched one (``mass_factor``, ``damping_factor`` on the modelled values, or the
    damping itself: a design for no hardware damping has no factor of it). Under a
    large mismatch another root can come nearer the designed pole than the pair's own:
    the continuation follows the pair."""
    pole = target_s(des)
    mode = stick_mode(des, near_s=pole)
    b0 = des.hardware_damping_n_s_per_m
    b1 = b0 * damping_factor if damping_n_s_per_m is None else damping_n_s_per_m
    for i in range(1, steps + 1):
        f = i / steps
        mode = stick_mode(des, mass_kg=des.mass_kg * mass_factor ** f,
                          damping_n_s_per_m=b0 + (b1 - b0) * f, near_s=pole)
        pole = mode.pole_s
    return mode


