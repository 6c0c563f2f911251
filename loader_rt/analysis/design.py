"""Frequency responses and the paper's design quantities (brief section 5, Figs. 10-13).

All functions broadcast over arrays of parameter sets; a chart family is one call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.loop import (
    ComplexArray,
    FloatArray,
    Loop,
    coefficients,
    continuous_stick_mode,
    sampled_stick_mode,
    spectral_radius,
)
from loader_rt.errors import ConfigError

#: The pilot's operating frequency used by Figs. 12 and 13.
PILOT_FREQUENCY_HZ = 1.0

_BISECTION_STEPS = 60
_BRACKET_DOUBLINGS = 60


def hybrid_terms(mass_kg: Any, damping_n_s_per_m: Any, period_s: Any, frequency_hz: Any
                 ) -> tuple[Any, Any, Any, Any]:
    """``(s, z, G, H0 / T)`` at ``frequency_hz`` for a hybrid loop (derivation in
    :func:`sampled_frequency_response`): ``s = j w``, ``z = e^{sT}``, the stick
    ``G(s) = 1 / (m s^2 + b s)`` and the hold's fundamental ``H0(s) / T``."""
    w = 2.0 * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    s = 1j * w
    z = np.exp(s * period_s)
    g = 1.0 / (mass_kg * s * s + damping_n_s_per_m * s)
    h0_over_t = (1.0 - 1.0 / z) / (s * period_s)
    return s, z, g, h0_over_t


def sampled_frequency_response(loop: Loop, frequency_hz: Any) -> ComplexArray:
    """Fundamental-harmonic response ``X / F`` [m/N] of the sampled loop.

    The stick is a continuous plant ``G(s) = 1 / (m s^2 + b s)`` driven by
    ``F(t) - f(t)``, where the feedback ``f`` is the ZOH staircase of the
    digital sequence ``f[n] = D_x(z) x[n] + D_v(z) x'[n]`` with

        D_x(z) = K z^-1 + K1 a5 z^-1 / (1 - a4 z^-1),   D_v(z) = b1 z^-1

    (brief section 2). Let ``P_x(z), P_v(z)`` be the pulse transfer functions
    from the held ``f[n]`` to the samples ``x[n], x'[n]`` (``Z{H0 G}`` and
    ``Z{H0 s G}``, exactly the recursion's ``a1, a2, a3``). For a pure
    sinusoid ``F e^{jwt}`` the samples of the open-loop response are
    ``G(jw) F e^{jwnT}`` and ``jw G(jw) F e^{jwnT}``: a sinusoid has no alias
    content, so the alias sum collapses and, with ``z = e^{jwT}``,

        f[n] = (D_x G + D_v jw G) F e^{jwnT} / (1 + D_x P_x + D_v P_v).

    The staircase of ``f[n] = Y e^{jwnT}`` has the fundamental
    ``(H0(jw) / T) Y e^{jwt}``, ``H0(jw) = (1 - e^{-jwT}) / (jw)`` (its other
    harmonics sit at ``w + k 2 pi / T``). Hence the fundamental of ``x``:

        X / F = G(jw) [1 - (H0(jw) / T) (D_x + jw D_v) G(jw) / (1 + D_x P_x + D_v P_v)].

    As ``T -> 0``: ``H0 / T -> 1``, ``P -> G``, ``D_x -> K + K1 K2 / (tau s + 1)``
    and this tends to the continuous ``1 / (m s^2 + (b + b1) s + K + K1 K2 / (tau s + 1))``.
    Checked against an exact hybrid time simulation in the tests.
    """
    c = coefficients(loop)
    m = loop.mass
    s, z, g, h0_over_t = hybrid_terms(m, loop.b, loop.period, frequency_hz)
    p_x = (c.a2 * (z - c.a3) + m * c.a1 * c.a1) / ((z - 1.0) * (z - c.a3))
    p_v = c.a1 / (z - c.a3)
    d_x = loop.k / z + loop.k1 * c.a5 / (z - c.a4)
    d_v = loop.b1 / z
    closed = g * (1.0 - h0_over_t * (d_x + s * d_v) * g / (1.0 + d_x * p_x + d_v * p_v))
    out: ComplexArray = np.asarray(closed, dtype=np.complex128)
    return out


def continuous_frequency_response(loop: Loop, frequency_hz: Any) -> ComplexArray:
    """``X / F`` [m/N] of the all-analog loop with the actuator-lag bob weight.

    ``1 / (m s^2 + (b + b1) s + K + K1 K2 / (tau s + 1))`` at ``s = j 2 pi f``.
    """
    s = 2j * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    stiffness = (
        loop.mass * s * s + (loop.b + loop.b1) * s + loop.k + loop.k1 * loop.k2 / (loop.tau * s + 1.0)
    )
    out: ComplexArray = np.asarray(1.0 / stiffness, dtype=np.complex128)
    return out


def continuous_damping(loop: Loop, zeta: Any = 0.7) -> FloatArray:
    """``b_c = 2 zeta sqrt((K + K1 K2) m)``: the damping that gives the all-analog
    loop the damping ratio ``zeta`` (brief section 3; the lag is ignored here,
    as in the paper's normalisation of Fig. 10)."""
    out: FloatArray = 2.0 * np.asarray(zeta, dtype=np.float64) * np.sqrt(loop.k_total * loop.mass)
    return out


def _bracket_up(
    loop: Loop, start: FloatArray, good: Any, *, what: str
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Double ``start`` until ``good(loop at b)`` holds; returns (b, found)."""
    b = np.array(start, dtype=np.float64)
    found = np.asarray(good(loop.replace(damping_n_s_per_m=b)), dtype=bool)
    for _ in range(_BRACKET_DOUBLINGS):
        if found.all():
            break
        b = np.where(found, b, 2.0 * b)
        found = np.asarray(good(loop.replace(damping_n_s_per_m=b)), dtype=bool)
    return b, found


def _bisect(loop: Loop, lo: FloatArray, hi: FloatArray, good: Any) -> FloatArray:
    """Vectorised bisection: ``good`` is False at ``lo`` and True at ``hi``; returns ``hi``."""
    lo = np.array(lo, dtype=np.float64)
    hi = np.array(hi, dtype=np.float64)
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(good(loop.replace(damping_n_s_per_m=mid)), dtype=bool)
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return hi


def stable_min_damping(loop: Loop) -> FloatArray:
    """Smallest hardware damping ``b`` [N s/m] that keeps the sampled loop stable.

    Bisection on the spectral radius of the closed-loop matrix (the other
    parameters of ``loop`` are kept; its ``damping_n_s_per_m`` is ignored).
    The stable set is ``b > b_min`` (tested as a property). Returns 0 where the
    loop is stable even without hardware damping.
    """

    def stable(lp: Loop) -> npt.NDArray[np.bool_]:
        ok: npt.NDArray[np.bool_] = spectral_radius(lp) < 1.0
        return ok

    zero = np.zeros(loop.shape)
    stable_at_zero = stable(loop.replace(damping_n_s_per_m=zero))
    start = np.maximum(continuous_damping(loop, 1.0), 1e-6)
    hi, found = _bracket_up(loop, start, stable, what="stability")
    b = _bisect(loop, zero, hi, stable)
    out: FloatArray = np.where(stable_at_zero, 0.0, np.where(found, b, np.nan))
    return out


def sampled_damping(loop: Loop, zeta: Any = 0.7) -> FloatArray:
    """Hardware damping ``b`` [N s/m] that gives the sampled loop's stick mode
    the damping ratio ``zeta`` (Fig. 10's ``b_0.7``).

    Vectorised bisection on the pole-based damping ratio of
    :func:`~loader_rt.analysis.loop.sampled_stick_mode`, starting from the
    stability boundary (``zeta = 0``) and going up (``zeta`` grows with ``b``
    through critical damping). ``nan`` where no damping reaches ``zeta``.
    """
    target = np.broadcast_to(np.asarray(zeta, dtype=np.float64), loop.shape)

    def damped(lp: Loop) -> npt.NDArray[np.bool_]:
        z = sampled_stick_mode(lp).zeta
        ok: npt.NDArray[np.bool_] = (spectral_radius(lp) < 1.0) & ~(z < target)
        return ok

    lo = stable_min_damping(loop)
    lo = np.where(np.isfinite(lo), lo, 0.0)
    start = np.maximum(np.maximum(lo, continuous_damping(loop, target)), 1e-6)
    hi, found = _bracket_up(loop, start, damped, what="damping")
    b = _bisect(loop, lo, hi, damped)
    out: FloatArray = np.where(found, b, np.nan)
    return out


@dataclass(frozen=True)
class Design:
    """Design quantities at a target damping ratio (arrays of the loop's shape).

    Attributes
    ----------
    omega_c_rad_per_s
        ``sqrt((K + K1 K2) / m)``.
    b_continuous_n_s_per_m
        ``b_c = 2 zeta sqrt((K + K1 K2) m)``.
    b_sampled_n_s_per_m
        Hardware damping giving the sampled loop ``zeta`` (pole-based).
    damping_ratio
        ``b_sampled / b_continuous`` (Fig. 10).
    omega_n_rad_per_s
        Natural frequency of the sampled stick mode at ``b_sampled`` (poles).
    frequency_ratio
        ``omega_n / omega_c`` (Fig. 11).
    phase_lag_deg
        Additional phase lag of stick position at ``frequency_hz`` (Fig. 12):
        ``arg X_c/F - arg X_s/F``, sampled loop at ``b_sampled`` against the
        continuous loop at ``b_c`` (positive = the sampled stick lags more).
    force_error
        Dynamic gradient-force error at ``frequency_hz`` (Fig. 13), a fraction:
        ``|K + j w b_sampled| / |K + j w b_c| - 1`` with ``K`` the static
        stiffness ``K + K1 K2``: the spring-plus-damper feel force per unit
        stick amplitude that the loader must be set up with (the hardware
        damping the sampled loop needs for ``zeta``) over the one the
        all-analog loop needs. 0 at zero frequency (static forces are right),
        positive = the pilot flies a heavier stick (brief section 5).
    stiffness_error
        The exact hybrid-loop counterpart: ``|F/X|_sampled / |F/X|_continuous - 1``
        from the fundamental-harmonic responses (sampled loop at
        ``b_sampled``, continuous at ``b_c``). It stays near 0: the delayed
        gradient force lags ``x`` and acts as negative damping, which the extra
        hardware damping just offsets, so the exact error shows as phase
        (``phase_lag_deg``), not as magnitude.
    stable_min_damping_n_s_per_m
        Smallest hardware damping that keeps the sampled loop stable.
    omega_c_t_over_2pi
        The charts' abscissa ``omega_c T / (2 pi)``.
    """

    omega_c_rad_per_s: FloatArray
    b_continuous_n_s_per_m: FloatArray
    b_sampled_n_s_per_m: FloatArray
    damping_ratio: FloatArray
    omega_n_rad_per_s: FloatArray
    frequency_ratio: FloatArray
    phase_lag_deg: FloatArray
    force_error: FloatArray
    stable_min_damping_n_s_per_m: FloatArray
    omega_c_t_over_2pi: FloatArray
    stiffness_error: FloatArray


def design(loop: Loop, zeta: Any = 0.7, *, frequency_hz: float = PILOT_FREQUENCY_HZ) -> Design:
    """All the design quantities of Figs. 10-13 for ``loop`` at damping ratio ``zeta``.

    ``loop.damping_n_s_per_m`` is ignored (it is what is being designed);
    ``software_damping_n_s_per_m`` is kept as given.
    """
    if not np.all(np.asarray(zeta) > 0):
        raise ConfigError("zeta must be positive")
    omega_c = loop.omega_c_rad_per_s
    b_c = continuous_damping(loop, zeta)
    b_s = sampled_damping(loop, zeta)
    sampled = loop.replace(damping_n_s_per_m=np.where(np.isfinite(b_s), b_s, b_c))
    mode = sampled_stick_mode(sampled)
    omega_n = np.where(np.isfinite(b_s), mode.omega_n_rad_per_s, np.nan)
    continuous = loop.replace(damping_n_s_per_m=b_c, software_damping_n_s_per_m=0.0)
    xs = sampled_frequency_response(sampled, frequency_hz)
    xc = continuous_frequency_response(continuous, frequency_hz)
    lag = np.degrees(np.angle(xc / xs))
    stiffness_error = np.abs(xc) / np.abs(xs) - 1.0
    w = 2.0 * np.pi * frequency_hz
    k_static = loop.k_total
    force_error = np.abs(k_static + 1j * w * b_s) / np.abs(k_static + 1j * w * b_c) - 1.0
    nan_if = ~np.isfinite(b_s)
    return Design(
        omega_c_rad_per_s=omega_c,
        b_continuous_n_s_per_m=b_c,
        b_sampled_n_s_per_m=b_s,
        damping_ratio=b_s / b_c,
        omega_n_rad_per_s=omega_n,
        frequency_ratio=omega_n / omega_c,
        phase_lag_deg=np.where(nan_if, np.nan, lag),
        force_error=np.where(nan_if, np.nan, force_error),
        stable_min_damping_n_s_per_m=stable_min_damping(loop),
        omega_c_t_over_2pi=omega_c * loop.period / (2.0 * np.pi),
        stiffness_error=np.where(nan_if, np.nan, stiffness_error),
    )


def continuous_design_mode(loop: Loop, zeta: Any = 0.7) -> FloatArray:
    """Natural frequency [rad/s] of the all-analog loop's stick mode at ``b_c``."""
    mode = continuous_stick_mode(loop.replace(damping_n_s_per_m=continuous_damping(loop, zeta)))
    return mode.omega_n_rad_per_s
