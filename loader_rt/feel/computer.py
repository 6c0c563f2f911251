"""The feel computer of one axis (brief sections 1 and 6).

Every frame it takes the sampled stick position ``x`` and velocity ``x'``
and computes both command forms:

- **legacy** force ``F = F_spring(x) + b1 x' + K_b (n_z - 1)``, which the
  loader holds for a frame (the paper's sampled loop, with its z^-1 delay);
- **gradient** set ``(K_eff, b, x0, F_ff)`` which the loader renders as
  ``K_eff (x - x0) + b x' + F_ff`` from its continuous ``x``, ``x'``
  (the paper's proposed implementation, section 6).

Bob weight: ``n_z = C1 + C2 delta_e`` with the elevator ``delta_e`` behind a
first-order actuator lag ``tau`` and gearing ``K2``. As in the brief's
recursion, ``delta_e[n] = a4 delta_e[n-1] + a5 x[n-1]`` with
``a4 = exp(-T/tau)``, ``a5 = K2 (1 - a4)`` (``tau = 0``: ``delta_e[n] = K2 x[n-1]``):
the elevator update uses the sample this frame received, and the command
computed now is applied one frame later.

In gradient mode the dynamic bob-weight force ``K_b C2 delta_e`` (and a
nonlinear spring) is resolved into a secant gradient ``F/x`` added to the
spring; within ``x_guard_m`` of the centre, where that division is
ill-conditioned, the static gradient (``dF/dx`` at the centre plus
``K_b C2 K2``) is used instead. The trim part ``K_b (C1 - 1)`` is a constant
force: it becomes ``F_ff``, never gradient. Damping for the target ``zeta``
is ``b = 2 zeta sqrt(K_eff m)`` less the loader's own hardware damping,
never negative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from loader_rt.analysis.loop import lag_coefficients
from loader_rt.analysis.model import table_force
from loader_rt.config import AxisConfig


@dataclass(frozen=True, slots=True)
class FeelParams:
    """Per-axis feel parameters, precomputed for a frame period."""

    period_s: float
    mass_kg: float
    hardware_damping_n_s_per_m: float
    gradient_n_per_m: float
    table_x_m: tuple[float, ...]
    table_f_n: tuple[float, ...]
    software_damping_n_s_per_m: float
    bob_weight_n_per_g: float
    nz_c1_g: float
    nz_c2_g_per_rad: float
    gearing_rad_per_m: float
    lag_a4: float
    lag_a5: float
    zeta: float
    force_limit_n: float
    x_guard_m: float = 1e-3
    gradient_max_n_per_m: float = 1e6
    actuator_lag_s: float = 0.0
    """The lag ``tau`` that ``lag_a4``/``lag_a5`` were computed from (the compensated
    design models it)."""

    @classmethod
    def from_axis(cls, axis: AxisConfig, period_s: float) -> FeelParams:
        """Parameters of ``axis`` at frame period ``period_s``."""
        lag_a4, lag_a5 = lag_coefficients(period_s, axis.actuator_lag_s, axis.gearing_rad_per_m)
        a4, a5 = float(lag_a4), float(lag_a5)
        xs = tuple(p[0] for p in axis.gradient_table)
        fs = tuple(p[1] for p in axis.gradient_table)
        return cls(
            period_s=period_s,
            mass_kg=axis.mass_kg,
            hardware_damping_n_s_per_m=axis.hardware_damping_n_s_per_m,
            gradient_n_per_m=axis.gradient_n_per_m,
            table_x_m=xs,
            table_f_n=fs,
            software_damping_n_s_per_m=axis.software_damping_n_s_per_m,
            bob_weight_n_per_g=axis.bob_weight_n_per_g,
            nz_c1_g=axis.nz_c1_g,
            nz_c2_g_per_rad=axis.nz_c2_g_per_rad,
            gearing_rad_per_m=axis.gearing_rad_per_m,
            lag_a4=a4,
            lag_a5=a5,
            zeta=axis.zeta,
            force_limit_n=axis.force_limit_n,
            actuator_lag_s=axis.actuator_lag_s,
        )

    @property
    def bob_weight_n_per_rad(self) -> float:
        """``K1 = K_b C2``."""
        return self.bob_weight_n_per_g * self.nz_c2_g_per_rad


class FeelState(NamedTuple):
    """What the feel computer remembers between frames (immutable; a named tuple, as
    :class:`FeelOutput`: built every frame of every axis, and a frozen dataclass costs
    several times more to construct)."""

    delta_e_rad: float = 0.0
    """Elevator deflection ``delta_e[n-1]``."""


class FeelOutput(NamedTuple):
    """One frame's result: the legacy force and the gradient set, plus parts
    (immutable; a named tuple for the cost of building one every frame)."""

    force_n: float
    """Legacy force command (spring + software damping + bob weight), limited."""
    spring_force_n: float
    damping_force_n: float
    bob_force_n: float
    """``K_b (n_z - 1)``: dynamic part plus trim offset."""
    n_z_g: float
    delta_e_rad: float
    gradient_n_per_m: float
    """``K_eff`` for the gradient command."""
    damping_n_s_per_m: float
    """Commanded (software) damping ``b`` for the gradient command."""
    centre_m: float
    offset_force_n: float
    """``F_ff``: the trim part of the bob weight."""


def spring_force(params: FeelParams, x_m: float) -> float:
    """Spring force at ``x_m``: ``K x`` or the nonlinear table (linear between
    points, extrapolated with the end segments)."""
    xs = params.table_x_m
    if not xs:
        return params.gradient_n_per_m * x_m
    return table_force(xs, params.table_f_n, x_m)


def centre_gradient(params: FeelParams) -> float:
    """Static spring gradient at the centre (``dF/dx`` at 0)."""
    if not params.table_x_m:
        return params.gradient_n_per_m
    h = params.x_guard_m
    return (spring_force(params, h) - spring_force(params, -h)) / (2 * h)


@dataclass(frozen=True, slots=True)
class FlightCondition:
    """What a flight model says about this frame (``loader_rt.flight``), in the feel
    computer's terms: it replaces the profile's static gradient and the algebraic
    ``n_z = C1 + C2 delta_e`` bob weight."""

    gradient_n_per_m: float
    """Spring gradient at the flight condition (q-feel), or the static one."""
    bob_fast_n: float
    """Bob-weight force of the model's ``n_z`` in the fast path."""
    bob_trim_n: float = 0.0
    """Slow bob-weight trim force (a constant ``F_ff`` in gradient mode)."""
    n_z_g: float = 1.0


def step(
    params: FeelParams, state: FeelState, position_m: float, velocity_m_per_s: float,
    condition: FlightCondition | None = None,
) -> tuple[FeelState, FeelOutput]:
    """One feel-computer frame from the sampled ``x``, ``x'``.

    With a ``condition`` from a flight model, the spring gradient is the scheduled one
    (a table is scaled by scheduled / static gradient) and the bob weight is the model's
    (its fast part resolved into the gradient in gradient mode, its trim part ``F_ff``).
    Returns the new state and the commands to apply from the next frame on.
    """
    x = position_m
    delta_e = params.lag_a4 * state.delta_e_rad + params.lag_a5 * x
    k_b = params.bob_weight_n_per_g
    xs = params.table_x_m  # (spring_force and centre_gradient inlined: every frame)
    f_spring = table_force(xs, params.table_f_n, x) if xs else params.gradient_n_per_m * x
    scale = 1.0
    if condition is None:
        c2 = params.nz_c2_g_per_rad
        n_z = params.nz_c1_g + c2 * delta_e
        trim_force = k_b * (params.nz_c1_g - 1.0)
        bob_dynamic = k_b * c2 * delta_e
        k_bob = k_b * c2 * params.gearing_rad_per_m
    else:
        n_z = condition.n_z_g
        trim_force, bob_dynamic = condition.bob_trim_n, condition.bob_fast_n
        scale = (condition.gradient_n_per_m / params.gradient_n_per_m
                 if params.gradient_n_per_m > 0 else 1.0)
        f_spring *= scale
        k_bob = 0.0  # the model's n_z is not linear in x: near the centre it is F_ff
    f_damp = params.software_damping_n_s_per_m * velocity_m_per_s
    limit = params.force_limit_n
    force = f_spring + f_damp + bob_dynamic + trim_force
    # max(-limit, min(limit, force)) and the clips below written out (every frame;
    # the same result for every float, NaN included)
    force = force if force < limit else limit
    force = force if force > -limit else -limit

    # gradient form: resolve the position-dependent forces into K_eff
    offset = trim_force
    if abs(x) > params.x_guard_m:
        k_eff = (f_spring + bob_dynamic) / x
    else:
        k_eff = (centre_gradient(params) if xs else params.gradient_n_per_m) * scale + k_bob
        if condition is not None:
            offset += bob_dynamic  # continuous with the resolved form at the guard
    k_max = params.gradient_max_n_per_m
    k_eff = k_eff if k_eff < k_max else k_max
    k_eff = k_eff if k_eff > 0.0 else 0.0
    b_total = 2.0 * params.zeta * math.sqrt(k_eff * params.mass_kg)
    b_cmd = b_total - params.hardware_damping_n_s_per_m
    b_cmd = b_cmd if b_cmd > 0.0 else 0.0
    # force, spring, damping, bob weight, n_z, delta_e, K_eff, b, x0, F_ff
    out = FeelOutput(force, f_spring, f_damp, bob_dynamic + trim_force, n_z, delta_e,
                     k_eff, b_cmd, 0.0, offset)
    return FeelState(delta_e), out


def gradient_force(out: FeelOutput, position_m: float, velocity_m_per_s: float) -> float:
    """Force the loader renders for a gradient set at ``x``, ``x'`` (without
    its hardware damping): ``K_eff (x - x0) + b x' + F_ff``."""
    return (
        out.gradient_n_per_m * (position_m - out.centre_m)
        + out.damping_n_s_per_m * velocity_m_per_s
        + out.offset_force_n
    )
