"""Pure dynamics of the control-loading servo (brief sections 1, 6 and 7).

The stick obeys ``m x'' + b_hw x' = F_pilot - F_loader - F_stop - F_friction``.
What the loader renders is a :class:`Drive`: a target :class:`Law` (passive, a held
force command, or the gradient law ``K (x - x0) + b x' + F_ff``), optionally faded in
from a start law. Between events every law is linear with constant coefficients,
so each inner step is integrated *exactly* with a precomputed discretisation of
``(m, c, k)`` (the 2x2 matrix exponential and its first two phi-functions):

- pilot force: first-order hold (linear interpolation between the inner grid points,
  exact for piecewise-linear profiles), with the interval split at the input's
  discontinuities (a step is applied at its exact instant);
- ``ideal_continuous``: the gradient law's ``K`` and ``b`` are part of the exact
  system (closed form; the brief's section 6 with an analog multiplier);
- otherwise the loader's inner servo loop samples ``K (x - x0) + b x' + F_ff`` at the
  start of each inner step (``LoaderConfig.inner_rate_hz``) and holds it (ZOH);
- electrical stops are stiff end springs, always integrated exactly (stable for any
  stop gradient); dead band and stop regimes are chosen at the start of each inner step;
- during a fade (engage, watchdog latch) the blended law is sampled at the inner rate,
  also with ``ideal_continuous``;
- Coulomb friction with static breakout: a stuck stick stays put until
  ``|net force| > breakout``; moving, friction opposes the velocity; when the
  velocity reaches zero within a step the stick sticks again if ``|net force|`` is
  below the static threshold (``breakout_n``, or ``friction_n`` if no breakout);
- the law force is limited to ``force_limit_n`` and its rate to
  ``slew_limit_n_per_s``; whenever a limit binds the step falls back to the sampled
  (held) evaluation.

Where nothing changes across a sample (a settled law, a flat pilot force, inside
the travel and the force limit) its inner steps are one affine map
(:mod:`loader_rt.plant.held`), from the first sample of a law on. The physical rules
(end stops, force limit, slew limit) live in :mod:`loader_rt.plant.hardware`, the
laws and their fade in :mod:`loader_rt.plant.law`, the exact step in
:mod:`loader_rt.plant.discrete`; everything here calls them.

Everything here is pure: state, parameters and inputs in, new state out; no clock,
no I/O, no module state (the held-law cache is the caller's, and moves no result).
Hot path in plain floats (faster than numpy for 2x2 systems).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from loader_rt.plant.discrete import discretise, inner_steps, step_key
from loader_rt.plant.hardware import (
    PlantParams,
    limit_law,
    stop_force,
    stop_regime,
)
from loader_rt.plant.held import HeldMaps, HeldSegment
from loader_rt.plant.law import PASSIVE, Coefficients, Drive, Law, blend

__all__ = [
    "PASSIVE",
    "ZERO_PILOT",
    "ConstantPilot",
    "Drive",
    "Law",
    "PilotForce",
    "PlantParams",
    "PlantState",
    "advance",
    "discretise",
    "flat_span",
    "law_force",
    "law_force_at",
    "stop_force",
]


# --------------------------------------------------------------------------- inputs


class PilotForce(Protocol):
    """A pilot's stick force as a function of time (seconds since the loader started).

    Right-continuous and piecewise smooth; discontinuities are reported by
    :meth:`breaks` so the integrator applies them at their exact instant.
    """

    def force_n(self, t_s: float) -> float:
        """Force at ``t_s`` (the right limit at a discontinuity)."""
        ...

    def left_force_n(self, t_s: float) -> float:
        """Left limit of the force at ``t_s`` (equals :meth:`force_n` where continuous)."""
        ...

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """Discontinuity instants strictly inside ``(t0_s, t1_s)``, increasing."""
        ...

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """True if the force is constant on ``[t0_s, t1_s)``."""
        ...


@dataclass(frozen=True, slots=True)
class ConstantPilot:
    """A constant pilot force (zero: hands off)."""

    value_n: float = 0.0

    def force_n(self, t_s: float) -> float:
        """The constant force."""
        return self.value_n

    def left_force_n(self, t_s: float) -> float:
        """The constant force."""
        return self.value_n

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """No discontinuities."""
        return ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """Always constant."""
        return True

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        """Constant for ever (see :func:`flat_span`)."""
        return self.value_n, math.inf


ZERO_PILOT = ConstantPilot(0.0)


def flat_span(pilot: PilotForce, t0_s: float) -> tuple[float, float] | None:
    """``(value_n, end_s)``: the pilot force is exactly ``value_n`` on ``[t0_s, end_s)``.

    An optional method of a pilot input, ``flat_until(t0_s)``, with a strong meaning:
    for every ``t0_s <= a < b < end_s``, ``force_n(a)`` and ``force_n(b)`` are
    ``value_n`` (the same float), ``constant_between(a, b)`` is true and
    ``breaks(a, b)`` is empty -- what :func:`advance` asks of the input before its
    closed-form sample, so a caller may skip those calls (conservative: a shorter span
    is always allowed). ``None`` (also for inputs without the method) promises nothing.
    """
    flat = getattr(pilot, "flat_until", None)
    if flat is None:
        return None
    span: tuple[float, float] | None = flat(t0_s)
    return span


# --------------------------------------------------------------------------- state


@dataclass(frozen=True, slots=True)
class PlantState:
    """Continuous state of one axis at time ``time_s``."""

    position_m: float = 0.0
    velocity_m_per_s: float = 0.0
    law_force_n: float = 0.0
    """Loader law force (after force and slew limits) applied at the end of the last step."""
    stuck: bool = False
    """Held by static friction."""
    time_s: float = 0.0


def law_force(state: PlantState, params: PlantParams, drive: Drive, t_s: float) -> float:
    """Law force the loader applies from ``t_s`` on (limited against ``state.law_force_n``).

    Use it after a command changes the drive at a sample instant to report the force
    the servo outputs from that instant.
    """
    return law_force_at(state.position_m, state.velocity_m_per_s, state.law_force_n,
                        state.stuck, params, drive, t_s)


def law_force_at(x_m: float, v_m_per_s: float, law_force_n: float, stuck: bool,
                 params: PlantParams, drive: Drive, t_s: float) -> float:
    """:func:`law_force` of the state ``(x_m, v_m_per_s, law_force_n, stuck)`` given as its
    floats (the one definition; no state object built)."""
    v = 0.0 if stuck else v_m_per_s
    k, c, f = drive.coefficients(x_m, t_s, params.dead_band_m)
    return limit_law(params, k * x_m + c * v + f, law_force_n, params.inner_step_s)


# --------------------------------------------------------------------------- integration


def advance(
    state: PlantState,
    params: PlantParams,
    drive: Drive,
    pilot: PilotForce,
    t0_s: float,
    t1_s: float,
    maps: HeldMaps | None = None,
) -> PlantState:
    """Integrate one axis from ``t0_s`` to ``t1_s`` under a constant ``drive``.

    The interval is cut into equal inner steps no longer than ``params.inner_step_s``
    (and at the pilot input's discontinuities). With ``ideal_continuous``, no friction,
    no fade and a constant pilot force, the whole interval is one exact step when the
    dead-band/stop regime and the limits do not change across it. Where nothing
    changes across the interval the inner steps run as one held-law map.

    Parameters
    ----------
    state
        State at ``t0_s`` (its ``time_s`` is not used).
    params
        Axis hardware.
    drive
        Law rendered on the whole interval (commands change it only at sample instants).
    pilot
        Pilot force ``F_pilot(t)``.
    t0_s, t1_s
        Interval, seconds on the pilot input's time base.
    maps
        The caller's cache of held-law maps (default: build the map, keep nothing). The
        result is the same either way.

    Returns
    -------
    PlantState
        State at ``t1_s``.
    """
    span = t1_s - t0_s
    if span <= 0.0:
        return state
    friction_on = params.friction_on
    fading = drive.fading(t0_s, t1_s)
    if (params.ideal_continuous and not friction_on and not fading
            and pilot.constant_between(t0_s, t1_s)):
        whole = _exact_interval(state, params, drive, pilot.force_n(t0_s), t0_s, t1_s)
        if whole is not None:
            return whole
    n = inner_steps(span, params.inner_step_s)
    if (not friction_on and not fading and not params.ideal_continuous and not state.stuck
            and params.slew_limit_n_per_s == math.inf):
        fast = _held_law_interval(state, params, drive, pilot, t0_s, t1_s, maps)
        if fast is not None:
            return fast
    cuts = pilot.breaks(t0_s, t1_s)
    if cuts:
        grid = sorted({t0_s + span * i / n for i in range(n + 1)} | set(cuts))
        grid = [t for t in grid if t0_s <= t <= t1_s]
    else:
        grid = [t0_s + span * i / n for i in range(n + 1)]
        grid[-1] = t1_s
    return _integrate(state, params, drive, pilot, grid, fading, bool(cuts))


def _exact_interval(
    state: PlantState, params: PlantParams, drive: Drive, fp: float, t0: float, t1: float
) -> PlantState | None:
    """One exact step for a linear regime; ``None`` if the regime or a limit changes."""
    if state.stuck:
        return None
    x, v = state.position_m, state.velocity_m_per_s
    dbm = params.dead_band_m
    k, c, f = drive.coefficients(x, t1, dbm)
    f_start = k * x + c * v + f
    if abs(f_start) > params.force_limit_n:
        return None
    if not math.isinf(params.slew_limit_n_per_s) and abs(f_start - state.law_force_n) > 1e-9:
        return None
    travel = params.travel_m
    ks, fs = stop_regime(params, x)
    co = discretise(params.mass_kg, params.hardware_damping_n_s_per_m + c, k + ks,
                    step_key(t1 - t0))
    u = fp - f - fs
    x1 = co[0] * x + co[1] * v + co[4] * u
    v1 = co[2] * x + co[3] * v + co[5] * u
    if drive.coefficients(x1, t1, dbm) != (k, c, f) or stop_regime(params, x1) != (ks, fs):
        return None
    if abs(x1) > travel and abs(x) <= travel:
        return None
    f_end = k * x1 + c * v1 + f
    if abs(f_end) > params.force_limit_n:
        return None
    if abs(f_end - f_start) > params.slew_limit_n_per_s * (t1 - t0):
        return None
    return PlantState(x1, v1, f_end, False, t1)


def _held_law_interval(
    state: PlantState, params: PlantParams, drive: Drive, pilot: PilotForce,
    t0: float, t1: float, maps: HeldMaps | None,
) -> PlantState | None:
    """The inner steps of :func:`_integrate` as one held-law map
    (:mod:`loader_rt.plant.held`), or ``None`` where an event may occur.

    Valid, and then equal to the step-by-step loop up to rounding, when nothing
    changes between the inner steps: no friction, fade, slew limit or dead band
    (checked by the caller and here), a pilot force constant on ``[t0, t1]``, and
    at every inner step start the stick inside the travel and the law force
    inside its limit -- both guaranteed by the map's bounds (conservative;
    anything closer falls back to the loop).
    """
    target, start = drive.target, drive.start
    dbm = params.dead_band_m
    if dbm > 0.0 and (target.dead_band or start.dead_band):
        return None
    if not pilot.constant_between(t0, t1) or pilot.breaks(t0, t1):
        return None  # (a break splits the loop's inner grid, even where the force is flat)
    fp = pilot.force_n(t0)
    if pilot.force_n(t1) != fp:
        return None  # the loop ramps into a step at t1 over its last inner step
    k, c, f = drive.coefficients(0.0, t1, dbm)
    seg = HeldSegment(params, maps if maps is not None else HeldMaps(), k, c, f, fp)
    got = seg.step(t1 - t0, state.position_m, state.velocity_m_per_s)
    if got is None:
        return None
    x1, v1, law, _ = got
    return PlantState(x1, v1, law, False, t1)


def _law_source(params: PlantParams, drive: Drive, fading: bool,
                t_end: float) -> Callable[[float, float], Coefficients]:
    """``(x, t) -> (k, c, f)`` of ``drive`` over one interval: fixed for a law without
    dead band or fade, the two laws' coefficients blended for a fade without dead band,
    else the drive asked at each inner step."""
    dbm = params.dead_band_m
    if dbm > 0.0 and (drive.target.dead_band or drive.start.dead_band):
        return lambda x, t: drive.coefficients(x, t, dbm)
    if not fading:
        fixed = drive.coefficients(0.0, t_end, dbm)
        return lambda x, t: fixed
    target = drive.target.coefficients(0.0, dbm)
    start = drive.start.coefficients(0.0, dbm)
    alpha = drive.alpha
    return lambda x, t: blend(alpha(t), start, target)


class _InnerStep:
    """One inner step of the servo loop (the module docstring's rules), its
    discretisation cached while the step's system does not change."""

    __slots__ = ("chw", "co", "friction_on", "key", "lim", "mu", "params", "slew", "slew_on",
                 "static")

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self.chw = params.hardware_damping_n_s_per_m
        self.lim = params.force_limit_n
        self.slew = params.slew_limit_n_per_s
        self.slew_on = not math.isinf(self.slew)
        self.friction_on = params.friction_on
        self.mu = params.friction_n
        self.static = params.static_friction_n
        self.key: tuple[float, float, float] | None = None
        self.co = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)

    def _coefficients(self, damping: float, stiffness: float, h: float) -> tuple[float, ...]:
        key = (damping, stiffness, h)
        if key != self.key:
            self.co = discretise(self.params.mass_kg, damping, stiffness, step_key(h))
            self.key = key
        return self.co

    def _exact_start(self, f_start: float, fprev: float) -> bool:
        """The ideal loop may start this step exactly: the law inside its limits."""
        lim = self.lim
        return -lim <= f_start <= lim and (not self.slew_on or abs(f_start - fprev) <= 1e-9)

    def _exact_end_ok(self, f_start: float, f_end: float, h: float) -> bool:
        lim = self.lim
        return -lim <= f_end <= lim and not (self.slew_on and abs(f_end - f_start) > self.slew * h)

    def run(self, x: float, v: float, fprev: float, stuck: bool, law: Coefficients,
            fa: float, fb: float, h: float, ideal: bool) -> tuple[float, float, float, bool]:
        """``(x, v, law force, stuck)`` after one step of ``h`` from ``(x, v)``, the pilot
        force going from ``fa`` to ``fb`` (first-order hold)."""
        k, c, f = law
        ks, fs = stop_regime(self.params, x)
        f_start = k * x + c * (0.0 if stuck else v) + f
        exact = ideal and self._exact_start(f_start, fprev)
        if exact:
            got = self._motion(x, v, stuck, fa, fb, h, k + ks, self.chw + c, -(f + fs), f_start)
            if got is not None and (got[4] or self._exact_end_ok(f_start, k * got[0] + c * got[1] + f, h)):
                return self._settle(got, law, fb, exact=True)
            # a limit binds inside the step: redo it sampled and held
        f_applied = limit_law(self.params, f_start, fprev, h)
        got = self._motion(x, v, stuck, fa, fb, h, ks, self.chw, -(f_applied + fs), f_applied)
        assert got is not None
        if not self.friction_on:
            return got[0], got[1], f_applied, False  # (_settle without friction: as moved)
        return self._settle(got, law, fb, exact=False)

    def _motion(self, x: float, v: float, stuck: bool, fa: float, fb: float, h: float,
                ke: float, ce: float, uc: float,
                f_applied: float) -> tuple[float, float, float, float, bool] | None:
        """``(x1, v1, f_applied, friction sign, held)`` of the step with stiffness ``ke``,
        damping ``ce`` and constant input ``uc``; ``held``: static friction holds the stick."""
        s = 0.0
        if self.friction_on:
            if stuck or v == 0.0:
                # At rest: static friction holds up to the breakout.
                ks, fs = stop_regime(self.params, x)
                fnet = fa - f_applied - (ks * x + fs)
                if abs(fnet) <= self.static:
                    return x, v, f_applied, 0.0, True
                s = 1.0 if fnet > 0.0 else -1.0
            else:
                s = 1.0 if v > 0.0 else -1.0
            uc -= s * self.mu
        co = self._coefficients(ce, ke, h)
        ua = fa + uc
        du = fb - fa
        return (co[0] * x + co[1] * v + co[4] * ua + co[6] * du,
                co[2] * x + co[3] * v + co[5] * ua + co[7] * du, f_applied, s, False)

    def _settle(self, got: tuple[float, float, float, float, bool], law: Coefficients,
                fb: float, *, exact: bool) -> tuple[float, float, float, bool]:
        x1, v1, f_applied, s, held = got
        if held:
            return x1, 0.0, f_applied, True
        k, c, f = law
        if exact:
            f_applied = k * x1 + c * v1 + f
        if s != 0.0 and v1 * s <= 0.0:
            # Velocity reached zero inside the step: stick if the net force is too weak.
            v1 = 0.0
            if exact:
                f_applied = k * x1 + f
            if abs(fb - f_applied - stop_force(self.params, x1)) <= self.static:
                return x1, 0.0, f_applied, True
        return x1, v1, f_applied, False


def _integrate(
    state: PlantState,
    params: PlantParams,
    drive: Drive,
    pilot: PilotForce,
    grid: list[float],
    fading: bool,
    split: bool,
) -> PlantState:
    """Step the inner grid ``grid`` (``split``: it holds pilot discontinuities)."""
    law_at = _law_source(params, drive, fading, grid[-1])
    ideal = params.ideal_continuous and not fading
    step = _InnerStep(params).run
    x, v = state.position_m, state.velocity_m_per_s
    fprev, stuck = state.law_force_n, state.stuck
    ta = grid[0]
    fa = pilot.force_n(ta)
    # Without discontinuities the left limit is the value: one pilot call per step.
    left = pilot.left_force_n if split else pilot.force_n
    for tb in grid[1:]:
        fb = left(tb)
        x, v, fprev, stuck = step(x, v, fprev, stuck, law_at(x, 0.5 * (ta + tb)), fa, fb,
                                  tb - ta, ideal)
        ta = tb
        fa = pilot.force_n(tb) if split else fb
    return PlantState(x, v, fprev, stuck, grid[-1])
