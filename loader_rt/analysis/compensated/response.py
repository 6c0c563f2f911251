"""Responses of the hybrid loop under the compensated law: the fundamental-harmonic
frequency response, the step response at the sampling instants (the brief's recursion
with the law in place of the legacy feedback) and the all-analog reference."""

from __future__ import annotations

from typing import Any

import numpy as np

from loader_rt.analysis.compensated.law import CompensatedDesign, split_gains
from loader_rt.analysis.compensated.plant import zoh
from loader_rt.analysis.design import hybrid_terms
from loader_rt.analysis.loop import ComplexArray, FloatArray, Loop, lag_coefficients
from loader_rt.errors import ConfigError

_poly = np.polynomial.polynomial


def frequency_response(des: CompensatedDesign, frequency_hz: Any, *,
                       mass_kg: float | None = None,
                       damping_n_s_per_m: float | None = None) -> ComplexArray:
    """Fundamental-harmonic ``X / F`` [m/N] of the hybrid loop under the compensated law.

    Same derivation as :func:`~loader_rt.analysis.design.sampled_frequency_response`
    (a sinusoid has no alias content, so the samples of the open-loop response are
    exact), with the law's ``D_x = nx / den + K1 a5 / (z - a4)`` and ``D_v = nv / den``.
    """
    m = des.mass_kg if mass_kg is None else mass_kg
    b = des.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m
    plant = des.plant(m, b)
    den, nx, nv = split_gains(des.theta, des.order)
    s, z, g, h0_over_t = hybrid_terms(m, b, des.period_s, frequency_hz)
    dz = _poly.polyval(z, plant.d)
    p_x = _poly.polyval(z, plant.nx) / dz
    p_v = _poly.polyval(z, plant.nv) / dz
    d_x = _poly.polyval(z, nx) / _poly.polyval(z, den) + plant.bob / _poly.polyval(z, plant.lag)
    d_v = _poly.polyval(z, nv) / _poly.polyval(z, den)
    # samples taken delta before the frame instants see the sinusoid e^{-j w delta} earlier
    early = np.exp(-s * des.sample_delay_s)
    closed = g * (1.0 - h0_over_t * (d_x + s * d_v) * g * early
                  / (1.0 + d_x * p_x + d_v * p_v))
    out: ComplexArray = np.asarray(closed, dtype=np.complex128)
    return out


def continuous_reference(des: CompensatedDesign) -> Loop:
    """The all-analog loop the design aims at: ``b = b_c``, same gradient, bob weight, lag."""
    k = des.k_effective_n_per_m - des.bob_weight_n_per_rad * des.gearing_rad_per_m
    return Loop(des.mass_kg, des.b_continuous_n_s_per_m, k, des.period_s,
                bob_weight_n_per_rad=des.bob_weight_n_per_rad,
                gearing_rad_per_m=des.gearing_rad_per_m, actuator_lag_s=des.actuator_lag_s)


def step_response(des: CompensatedDesign, n_samples: int, *, mass_kg: float | None = None,
                  damping_n_s_per_m: float | None = None,
                  initial_state: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Unit-step response (case I by default) at the sampling instants, normalised by
    the static position ``1 / (K + K1 K2)``: the brief's recursion (section 2) with the
    compensated law in place of ``u[n]``'s feedback. ``initial_state`` ``(x[0], x'[0])``
    gives case II (see :func:`~loader_rt.analysis.step.async_initial_state`).

    With ``des.sample_delay_s = delta`` sample ``n`` is taken at ``nT - delta`` (the step
    still arrives at the frame instant 0): each frame is integrated exactly in two parts,
    ``delta`` under the previous command, then ``T - delta`` under the new one."""
    if n_samples < 1:
        raise ConfigError(f"n_samples must be at least 1, got {n_samples}")
    m = des.mass_kg if mass_kg is None else mass_kg
    b = des.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m
    dly = des.sample_delay_s
    a1, a2, a3 = zoh(m, b, des.period_s - dly)
    if dly > 0:
        b1_, b2_, b3_ = zoh(m, b, dly)
    d = des.order
    alpha, beta, e = des.alpha, des.beta, des.e
    lag = des.actuator_lag_s > 0
    lag_a4, lag_a5 = lag_coefficients(des.period_s, des.actuator_lag_s, des.gearing_rad_per_m)
    a4, a5 = float(lag_a4), float(lag_a5)
    k1 = des.bob_weight_n_per_rad if lag else 0.0
    xs = [0.0] * d  # x[n-1], x[n-2], ...
    qs = [0.0] * d  # q[n-1], q[n-2], ...
    x, v = initial_state
    v_prev, delta_e, f_prev = 0.0, 0.0, 0.0
    out = np.empty(n_samples)
    with np.errstate(over="ignore", invalid="ignore"):
        for n in range(n_samples):
            out[n] = x
            delta_e = a4 * delta_e + a5 * xs[0]
            q = sum(alpha[i] * xs[i] for i in range(d)) + beta * v_prev - sum(
                e[i] * qs[i] for i in range(d))
            f = q + k1 * delta_e
            xs = [x, *xs[:-1]]
            qs = [q, *qs[:-1]]
            v_prev = v
            if dly > 0:  # [nT - delta, nT): previous command, pilot from t = 0 on
                u = (1.0 if n > 0 else 0.0) - f_prev
                x, v = x + m * b1_ * v + b2_ * u, b3_ * v + b1_ * u
            u = 1.0 - f
            x, v = x + m * a1 * v + a2 * u, a3 * v + a1 * u
            f_prev = f
    position: FloatArray = out * des.k_effective_n_per_m
    return position

