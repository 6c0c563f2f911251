"""The loop's fixed parts as polynomials in ``z``: the ZOH-exact stick and the
bob-weight actuator lag (brief section 2), optionally with a sample age."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loader_rt.analysis.compensated.polynomials import add, mul
from loader_rt.analysis.loop import FloatArray, lag_coefficients, plant_coefficients
from loader_rt.errors import ConfigError


@dataclass(frozen=True)
class Plant:
    """The loop's fixed parts as polynomials in ``z`` (ascending coefficients)."""

    d: FloatArray
    """``(z - 1)(z - a3)``."""
    nx: FloatArray
    """``a2 z + m a1^2 - a2 a3`` (stick position per held force)."""
    nv: FloatArray
    """``a1 (z - 1)`` (stick velocity per held force)."""
    lag: FloatArray
    """``z - a4`` with actuator lag, else ``1``."""
    bob: float
    """``K1 a5`` with actuator lag, else 0 (folded into the gradient)."""


def zoh(mass_kg: float, damping_n_s_per_m: float, step_s: float) -> tuple[float, float, float]:
    """The brief's ``(a1, a2, a3)`` of one scalar stick over ``step_s`` (section 2)."""
    a1, a2, a3 = plant_coefficients(
        np.asarray(mass_kg, dtype=np.float64), np.asarray(damping_n_s_per_m, dtype=np.float64),
        np.asarray(step_s, dtype=np.float64))
    return float(a1), float(a2), float(a3)


def plant_polynomials(
    mass_kg: float, damping_n_s_per_m: float, period_s: float,
    bob_weight_n_per_rad: float = 0.0, gearing_rad_per_m: float = 0.0,
    actuator_lag_s: float = 0.0, sample_delay_s: float = 0.0,
) -> Plant:
    """The ZOH-exact stick (brief section 2) and the bob-weight lag as polynomials.

    ``sample_delay_s`` ``delta`` (``0 <= delta < T``): the state the computer uses at
    frame ``k`` was sampled at ``kT - delta`` (loader sample age, transport), while the
    commands still switch at the frame instants. Then ``s[k+1] = Phi(T) s[k] +
    Phi(T - delta) Gamma(delta) u[k-1] + Gamma(T - delta) u[k]``: the stick's pulse
    transfer gains a ``z^-1`` term, ``X/U = Nx / (z D)`` with ``Nx`` of degree 2.
    """
    m = mass_kg
    a1, a2, a3 = zoh(m, damping_n_s_per_m, period_s)
    if sample_delay_s > 0:
        if not sample_delay_s < period_s:
            raise ConfigError(f"sample_delay_s must be below the period, got {sample_delay_s!r}")
        d1, d2, _ = zoh(m, damping_n_s_per_m, sample_delay_s)
        r1, r2, r3 = zoh(m, damping_n_s_per_m, period_s - sample_delay_s)
        ga_x, ga_v = d2 + m * r1 * d1, r3 * d1  # Phi(T - delta) Gamma(delta)
        gb_x, gb_v = r2, r1  # Gamma(T - delta)
        # adj(zI - Phi) (Gb z + Ga): x row [z - a3, m a1], v row [0, z - 1]
        nx = add(mul([-a3, 1.0], [ga_x, gb_x]), m * a1 * np.array([ga_v, gb_v]))
        nv = mul([-1.0, 1.0], [ga_v, gb_v])
        d = mul([0.0, 1.0], [a3, -1.0 - a3, 1.0])
    else:
        d = np.array([a3, -1.0 - a3, 1.0])
        nx = np.array([m * a1 * a1 - a2 * a3, a2])
        nv = np.array([-a1, a1])
    if actuator_lag_s > 0:
        a4 = float(lag_coefficients(period_s, actuator_lag_s, gearing_rad_per_m)[0])
        lag = np.array([-a4, 1.0])
        bob = bob_weight_n_per_rad * gearing_rad_per_m * (1.0 - a4)
    else:
        lag, bob = np.array([1.0]), 0.0
    return Plant(d=d, nx=nx, nv=nv, lag=lag, bob=bob)

