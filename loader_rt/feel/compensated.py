"""The compensated force law of one axis, per frame (issue 12; brief sections 1, 2, 5).

On the wire this is legacy mode: a ``ForceCmd`` computed from the state sampled at
frame ``k`` and applied (held) during frame ``k + 1``. The law is the one designed in
:mod:`loader_rt.analysis.compensated` (see its docstring for the derivation):

    f[k+1] = w[k+1] + sum_i alpha_i x[k+1-i] + beta v[k] - sum_i e_i q[k+1-i]
    q[j]   = (force applied during frame j) - w[j]

``w`` is the feed-forward: trim ``K_b (C1 - 1)``, the lagged bob weight
``K_b C2 delta_e`` (with actuator lag; without lag the bob weight is folded into the
compensated gradient ``K + K1 K2``), and for a nonlinear spring the remainder
``F_s(x) - K_loc x`` about the local gradient ``K_loc``. Statically the law renders
exactly ``F_s(x) + K_b (n_z - 1)``, like legacy mode.

API for the frame loop (one axis)
---------------------------------
At start-up (and whenever the scheduled gradient changes, or the operating point moves
to another segment of a gradient table)::

    law = design_law(params)                        # FeelParams of the axis
    law = design_law(params, position_m=x)          # local gradient of a table at x
    law = design_law(params, gradient_n_per_m=k)    # gradient scheduled from outside

It raises ``StabilityError`` (one line, naming the cause) when the design's margin to
the unit circle is too small; ``AnalysisError`` if the design is singular. A design
costs about a millisecond (``tools/bench_compensated.py``); for a gradient that changes
every frame, :class:`LawTable` precomputes designs over a gradient range at start-up, and
``LawTable.for_spring(params)`` one per local gradient of a spring table (then
``table.law_at(params, x)`` per frame). Give the loader about twice the continuous
damping ``2 zeta sqrt(K_eff m)`` at ``omega_c T / 2 pi = 0.2`` (the design refuses a law
that is unstable on its own, which with a clamped stick or at a stop would run away).

When the mode is switched on (engaged or not)::

    state = seed(law, params, x, v)                 # last sampled x, v

Every frame, with the sampled ``(x, v)`` and the force *applied during this frame*:
the ``ForceCommand`` published at this frame's start (computed in the previous frame),
exactly as sent, after fade gain, blend offset and limit; for the first frame after a
switch, the force the previous mode is rendering (``rt.last_rendered_n``)::

    state, out = step(law, params, state, x, v, applied_n)
    queue ForceCommand(gain * out.force_n + blend)  # published at the next frame's start
    applied_n = that queued value                   # what to pass next frame

Because ``q`` records the force actually applied, fading by scaling the output is
stable for every gain in ``(0, 1]`` (checked by ``analysis.compensated.margins``) and a
force limit cannot wind the law up. Redesigning keeps the state: the history is of
physical quantities (positions, applied forces), so a new ``law`` continues from it.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from loader_rt.analysis.compensated import (
    DEFAULT_MIN_MARGIN,
    DEFAULT_ROBUST,
    AxisDesigns,
    CompensatedDesign,
    design_axis,
    design_compensated,
)
from loader_rt.analysis.loop import Loop
from loader_rt.analysis.model import table_gradient, table_gradients
from loader_rt.config import AxisConfig
from loader_rt.errors import ConfigError
from loader_rt.feel.computer import FeelParams, spring_force


@dataclass(frozen=True, slots=True)
class CompensatedLaw:
    """The gains of one design (see :mod:`loader_rt.analysis.compensated`)."""

    order: int
    alpha: tuple[float, ...]
    beta: float
    e: tuple[float, ...]
    spring_gradient_n_per_m: float
    """Local spring gradient ``K_loc`` the design was made for (without bob weight)."""
    fold_bob: bool
    """No actuator lag: the bob weight is part of the compensated gradient."""
    dc_n_per_m: float
    """``C_x(1)``: static stiffness of the compensated part (``K_loc`` or ``K_loc + K1 K2``)."""
    ramp_n_s_per_m: float
    """``(C_x'(1) T + C_v(1))``: the compensated part's steady force per unit velocity on a
    ramp (used to seed bumplessly)."""


def _ramp_constants(order: int, alpha: tuple[float, ...], beta: float, e: tuple[float, ...],
                    period_s: float) -> tuple[float, float]:
    poly = np.polynomial.polynomial
    den = np.array([*e[::-1], 1.0])
    nx = np.array(alpha[::-1])
    nv = np.zeros(order)
    nv[order - 1] = beta
    d1 = float(poly.polyval(1.0, den))
    cx1 = float(poly.polyval(1.0, nx)) / d1
    dcx1 = (float(poly.polyval(1.0, poly.polyder(nx))) * d1
            - float(poly.polyval(1.0, nx)) * float(poly.polyval(1.0, poly.polyder(den)))) / d1**2
    cv1 = float(poly.polyval(1.0, nv)) / d1
    return cx1, dcx1 * period_s + cv1


def local_spring_gradient(params: FeelParams, position_m: float = 0.0) -> float:
    """``K`` or the gradient table's ``dF/dx`` at ``position_m`` (analysis.model's rule)."""
    if not params.table_x_m:
        return params.gradient_n_per_m
    return table_gradient(params.table_x_m, params.table_f_n, position_m)


def design_law(
    params: FeelParams, *, position_m: float = 0.0, gradient_n_per_m: float | None = None,
    robust: tuple[str, ...] = DEFAULT_ROBUST, min_margin: float = DEFAULT_MIN_MARGIN,
    sample_delay_s: float = 0.0,
) -> CompensatedLaw:
    """Design the law on the local gradient (or a scheduled ``gradient_n_per_m``).

    The modelled stick is ``params.mass_kg`` with the loader's hardware damping
    ``params.hardware_damping_n_s_per_m`` (set it to ``2 zeta sqrt(K_eff m)``); the target
    damping ratio is ``params.zeta``. ``sample_delay_s``: how long before the frame
    instant the loader sampled the state the frame uses (loader sample age plus transport;
    0 when the loader samples exactly at the frame instants). The law's structure is the
    same; only its gains change.
    """
    k = local_spring_gradient(params, position_m) if gradient_n_per_m is None else gradient_n_per_m
    loop = Loop(params.mass_kg, params.hardware_damping_n_s_per_m, k, params.period_s,
                bob_weight_n_per_rad=params.bob_weight_n_per_rad,
                gearing_rad_per_m=params.gearing_rad_per_m, actuator_lag_s=params.actuator_lag_s)
    des = design_compensated(loop, params.zeta, robust=robust, min_margin=min_margin,
                             sample_delay_s=sample_delay_s)
    return law_of(des, k)


def law_of(des: CompensatedDesign, spring_gradient_n_per_m: float) -> CompensatedLaw:
    """The per-frame law of an analysis design made for the local spring gradient
    ``spring_gradient_n_per_m`` (the gains and the ramp constants that seed it)."""
    dc, ramp = _ramp_constants(des.order, des.alpha, des.beta, des.e, des.period_s)
    return CompensatedLaw(order=des.order, alpha=des.alpha, beta=des.beta, e=des.e,
                          spring_gradient_n_per_m=spring_gradient_n_per_m,
                          fold_bob=des.actuator_lag_s <= 0, dc_n_per_m=dc, ramp_n_s_per_m=ramp)


@dataclass(frozen=True, slots=True)
class CompensatedState:
    """What the law remembers between frames (all physical quantities)."""

    x_m: tuple[float, ...] = ()
    """Previous samples ``x[k-1], x[k-2], ...`` (``order - 1`` of them)."""
    q_n: tuple[float, ...] = ()
    """``q[k-1], q[k-2], ...``: applied force minus feed-forward (``order - 1``)."""
    feedforward_n: float = 0.0
    """``w[k]``: the feed-forward part of the command applied during this frame."""
    delta_e_rad: float = 0.0
    """Elevator ``delta_e[k]``."""


@dataclass(frozen=True, slots=True)
class CompensatedOutput:
    """One frame's result."""

    force_n: float
    """Force to send (applied during the next frame), limited to ``force_limit_n``."""
    feedforward_n: float
    spring_force_n: float
    bob_force_n: float
    """``K_b (n_z - 1)``: dynamic part plus trim."""
    n_z_g: float
    delta_e_rad: float


def _feedforward(law: CompensatedLaw, params: FeelParams, x: float,
                 delta_e: float) -> tuple[float, float, float]:
    """``(w, spring force, bob force)`` for the command computed from sample ``x``."""
    k_b = params.bob_weight_n_per_g
    trim = k_b * (params.nz_c1_g - 1.0)
    bob_dynamic = k_b * params.nz_c2_g_per_rad * delta_e
    f_spring = spring_force(params, x)
    w = trim + (f_spring - law.spring_gradient_n_per_m * x)
    if not law.fold_bob:
        w += bob_dynamic
    return w, f_spring, trim + bob_dynamic


def step(law: CompensatedLaw, params: FeelParams, state: CompensatedState, position_m: float,
         velocity_m_per_s: float, applied_n: float) -> tuple[CompensatedState, CompensatedOutput]:
    """One frame: samples ``x[k], v[k]`` and the force applied during frame ``k`` in,
    the force for frame ``k + 1`` out."""
    x = position_m
    q_now = applied_n - state.feedforward_n
    delta_e = params.lag_a4 * state.delta_e_rad + params.lag_a5 * x
    w, f_spring, f_bob = _feedforward(law, params, x, delta_e)
    alpha, e = law.alpha, law.e
    xs, qs = state.x_m, state.q_n
    q = alpha[0] * x + law.beta * velocity_m_per_s - e[0] * q_now
    for i in range(1, law.order):
        q += alpha[i] * xs[i - 1] - e[i] * qs[i - 1]
    limit = params.force_limit_n
    force = max(-limit, min(limit, q + w))
    keep = law.order - 1
    new = CompensatedState(x_m=(x, *xs)[:keep], q_n=(q_now, *qs)[:keep], feedforward_n=w,
                           delta_e_rad=delta_e)
    n_z = params.nz_c1_g + params.nz_c2_g_per_rad * delta_e
    return new, CompensatedOutput(force_n=force, feedforward_n=w, spring_force_n=f_spring,
                                  bob_force_n=f_bob, n_z_g=n_z, delta_e_rad=delta_e)


def seed(law: CompensatedLaw, params: FeelParams, position_m: float,
         velocity_m_per_s: float) -> CompensatedState:
    """A history consistent with the stick having moved at constant ``velocity_m_per_s``
    through ``position_m`` under this law for ever (exact steady ramp response), so the
    first command after switching the mode on continues smoothly."""
    t = params.period_s
    v = velocity_m_per_s
    keep = law.order - 1
    xs = tuple(position_m - (i + 1) * v * t for i in range(keep + 1))  # x[k-1], x[k-2], ...
    qs = tuple(law.dc_n_per_m * xj + law.ramp_n_s_per_m * v for xj in xs)
    # elevator on the ramp: delta_e = G x with G(z) = a5 / (z - a4), so on a ramp
    # delta_e[k] = G(1) x[k] + G'(1) v T (the steady ramp response of an LTI filter)
    a4, a5 = params.lag_a4, params.lag_a5
    delta_e = a5 / (1.0 - a4) * position_m - a5 / (1.0 - a4) ** 2 * v * t
    w, _, _ = _feedforward(law, params, xs[0], delta_e)
    return CompensatedState(x_m=xs[:keep], q_n=qs[:keep], feedforward_n=w, delta_e_rad=delta_e)


def ramp_force(law: CompensatedLaw, state: CompensatedState, position_m: float,
               velocity_m_per_s: float) -> float:
    """The force this law would be applying now had the stick moved on the seeded ramp
    (``q[k] + w[k]``): the value to pass as ``applied_n`` on the first frame when the
    previous mode's rendered force is not known."""
    return law.dc_n_per_m * position_m + law.ramp_n_s_per_m * velocity_m_per_s \
        + state.feedforward_n


class LawTable:
    """Designs precomputed over a gradient range at start-up; ``law(k)`` returns the
    design for the nearest tabulated gradient (no design on the frame path)."""

    def __init__(self, params: FeelParams, gradients_n_per_m: list[float] | tuple[float, ...],
                 *, robust: tuple[str, ...] = DEFAULT_ROBUST,
                 min_margin: float = DEFAULT_MIN_MARGIN) -> None:
        ks = sorted(float(k) for k in gradients_n_per_m)
        if not ks:
            raise ConfigError("LawTable needs at least one gradient")
        self.gradients_n_per_m = tuple(ks)
        self.laws = tuple(design_law(params, gradient_n_per_m=k, robust=robust,
                                     min_margin=min_margin) for k in ks)

    @classmethod
    def from_designs(cls, designs: AxisDesigns) -> LawTable:
        """The table of an axis's analysis designs (:func:`~loader_rt.analysis.compensated.
        design_axis`, made once at start-up and shared with the stability guard)."""
        table = cls.__new__(cls)
        table.gradients_n_per_m = designs.gradients_n_per_m
        table.laws = tuple(law_of(des, k) for k, des in
                           zip(designs.gradients_n_per_m, designs.designs, strict=True))
        return table

    @classmethod
    def for_axis(cls, axis: AxisConfig, period_s: float) -> LawTable:
        """:meth:`from_designs` of :func:`~loader_rt.analysis.compensated.design_axis`:
        ``StabilityError`` (one line, naming the axis and the gradient) if any is refused."""
        return cls.from_designs(design_axis(axis, period_s))

    @classmethod
    def for_spring(cls, params: FeelParams, *, robust: tuple[str, ...] = DEFAULT_ROBUST,
                   min_margin: float = DEFAULT_MIN_MARGIN) -> LawTable:
        """One design per local gradient the spring presents (each table segment and
        break point; just ``K`` without a table): build at start-up, then
        :meth:`law_at` per frame. Raises ``StabilityError`` if any is refused."""
        ks = (table_gradients(params.table_x_m, params.table_f_n) if params.table_x_m
              else (params.gradient_n_per_m,))
        return cls(params, ks, robust=robust, min_margin=min_margin)

    def law_at(self, params: FeelParams, position_m: float) -> CompensatedLaw:
        """The design for the local gradient at ``position_m``."""
        return self.law(local_spring_gradient(params, position_m))

    def law(self, gradient_n_per_m: float) -> CompensatedLaw:
        """The design whose gradient is nearest to ``gradient_n_per_m``."""
        ks = self.gradients_n_per_m
        i = bisect.bisect_left(ks, gradient_n_per_m)
        if i == 0:
            return self.laws[0]
        if i == len(ks):
            return self.laws[-1]
        return self.laws[i] if ks[i] - gradient_n_per_m < gradient_n_per_m - ks[i - 1] \
            else self.laws[i - 1]
