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

Everything here is pure: state, parameters and inputs in, new state out; no clock,
no I/O. Hot path in plain floats (faster than numpy for 2x2 systems).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

from loader_rt.config import AxisConfig, LoaderConfig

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
    "held_law_map",
    "law_force",
    "reset_map_cache",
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


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Hardware of one loaded axis (``AxisConfig`` + ``LoaderConfig``, brief section 7)."""

    mass_kg: float
    hardware_damping_n_s_per_m: float
    inner_step_s: float = 1e-4
    """Inner servo-loop step ``1 / inner_rate_hz``."""
    ideal_continuous: bool = False
    travel_m: float = math.inf
    stop_gradient_n_per_m: float = 0.0
    friction_n: float = 0.0
    breakout_n: float = 0.0
    dead_band_m: float = 0.0
    force_limit_n: float = math.inf
    slew_limit_n_per_s: float = math.inf

    @classmethod
    def from_config(cls, axis: AxisConfig, loader: LoaderConfig) -> PlantParams:
        """Parameters of ``axis`` on the loader ``loader``."""
        return cls(
            mass_kg=axis.mass_kg,
            hardware_damping_n_s_per_m=axis.hardware_damping_n_s_per_m,
            inner_step_s=1.0 / loader.inner_rate_hz,
            ideal_continuous=loader.ideal_continuous,
            travel_m=axis.travel_m,
            stop_gradient_n_per_m=axis.stop_gradient_n_per_m,
            friction_n=axis.friction_n,
            breakout_n=axis.breakout_n,
            dead_band_m=axis.dead_band_m,
            force_limit_n=axis.force_limit_n,
            slew_limit_n_per_s=axis.slew_limit_n_per_s,
        )

    @property
    def static_friction_n(self) -> float:
        """Force a stuck stick holds: the breakout, or the Coulomb friction if none."""
        return self.breakout_n if self.breakout_n > 0 else self.friction_n


@dataclass(frozen=True, slots=True)
class Law:
    """Loader force law ``K dz(x - x0) + b x' + F`` (``dz`` = dead band when enabled).

    Passive is all zeros, a legacy force command is ``force_n`` alone, the gradient
    command is ``(K, b, x0, F_ff)`` with ``dead_band=True``.
    """

    gradient_n_per_m: float = 0.0
    damping_n_s_per_m: float = 0.0
    centre_m: float = 0.0
    force_n: float = 0.0
    dead_band: bool = False

    @classmethod
    def force(cls, force_n: float) -> Law:
        """A held force command (legacy mode, DAC with zero-order hold)."""
        return cls(force_n=force_n)

    @classmethod
    def gradient(
        cls, gradient_n_per_m: float, damping_n_s_per_m: float, centre_m: float = 0.0,
        offset_force_n: float = 0.0,
    ) -> Law:
        """The gradient command of brief section 6 (dead band applies)."""
        return cls(gradient_n_per_m, damping_n_s_per_m, centre_m, offset_force_n, True)

    @classmethod
    def spring(cls, gradient_n_per_m: float, damping_n_s_per_m: float) -> Law:
        """A plain centring spring about 0 (the watchdog's safe state)."""
        return cls(gradient_n_per_m, damping_n_s_per_m)

    def coefficients(self, x_m: float, dead_band_m: float) -> tuple[float, float, float]:
        """``(k, c, f)`` with the law equal to ``k x + c x' + f`` in the regime of ``x_m``."""
        k = self.gradient_n_per_m
        f = self.force_n - k * self.centre_m
        if self.dead_band and dead_band_m > 0.0 and k != 0.0:
            e = x_m - self.centre_m
            if e > dead_band_m:
                f -= k * dead_band_m
            elif e < -dead_band_m:
                f += k * dead_band_m
            else:
                return 0.0, self.damping_n_s_per_m, self.force_n
        return k, self.damping_n_s_per_m, f

    def value_n(self, x_m: float, v_m_per_s: float, dead_band_m: float) -> float:
        """The law's force at position ``x_m`` and velocity ``v_m_per_s`` (no limits)."""
        k, c, f = self.coefficients(x_m, dead_band_m)
        return k * x_m + c * v_m_per_s + f


PASSIVE = Law()


def _smoothstep(u: float) -> float:
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True, slots=True)
class Drive:
    """What the loader renders: ``(1 - a) start + a target`` with ``a`` rising from 0 to 1
    over ``[fade_start_s, fade_start_s + fade_s]`` (smoothstep: no force or force-rate step)."""

    target: Law = PASSIVE
    start: Law = PASSIVE
    fade_start_s: float = 0.0
    fade_s: float = 0.0

    def alpha(self, t_s: float) -> float:
        """Blend weight of the target at ``t_s``."""
        if self.fade_s <= 0.0:
            return 1.0
        return _smoothstep((t_s - self.fade_start_s) / self.fade_s)

    def fading(self, t0_s: float, t1_s: float) -> bool:
        """True if the blend changes anywhere in ``(t0_s, t1_s)``."""
        return (
            self.fade_s > 0.0
            and t0_s < self.fade_start_s + self.fade_s
            and t1_s > self.fade_start_s
        )

    def coefficients(self, x_m: float, t_s: float, dead_band_m: float) -> tuple[float, float, float]:
        """Blended ``(k, c, f)`` at position ``x_m`` and time ``t_s``."""
        a = self.alpha(t_s)
        k2, c2, f2 = self.target.coefficients(x_m, dead_band_m)
        if a >= 1.0:
            return k2, c2, f2
        k1, c1, f1 = self.start.coefficients(x_m, dead_band_m)
        return k1 + a * (k2 - k1), c1 + a * (c2 - c1), f1 + a * (f2 - f1)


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


def stop_force(params: PlantParams, x_m: float) -> float:
    """Electrical end-stop force at ``x_m`` (stiff spring beyond ``+/- travel_m``)."""
    if x_m > params.travel_m:
        return params.stop_gradient_n_per_m * (x_m - params.travel_m)
    if x_m < -params.travel_m:
        return params.stop_gradient_n_per_m * (x_m + params.travel_m)
    return 0.0


def _limit(params: PlantParams, target: float, previous: float, step_s: float) -> float:
    d = target - previous
    max_d = params.slew_limit_n_per_s * step_s
    if d > max_d:
        target = previous + max_d
    elif d < -max_d:
        target = previous - max_d
    lim = params.force_limit_n
    return lim if target > lim else -lim if target < -lim else target


def law_force(state: PlantState, params: PlantParams, drive: Drive, t_s: float) -> float:
    """Law force the loader applies from ``t_s`` on (limited against ``state.law_force_n``).

    Use it after a command changes the drive at a sample instant to report the force
    the servo outputs from that instant.
    """
    x, v = state.position_m, 0.0 if state.stuck else state.velocity_m_per_s
    k, c, f = drive.coefficients(x, t_s, params.dead_band_m)
    return _limit(params, k * x + c * v + f, state.law_force_n, params.inner_step_s)


# --------------------------------------------------------------------------- discretisation


def _mm(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    return (a[0] * b[0] + a[1] * b[2], a[0] * b[1] + a[1] * b[3],
            a[2] * b[0] + a[3] * b[2], a[2] * b[1] + a[3] * b[3])


@functools.lru_cache(maxsize=1024)
def discretise(
    mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float, step_s: float
) -> tuple[float, float, float, float, float, float, float, float]:
    """Exact discretisation of ``m x'' + c x' + k x = u`` over ``step_s``.

    With ``z = (x, x')``, ``A = [[0, 1], [-k/m, -c/m]]``, ``B = (0, 1/m)`` and the input
    linear over the step, ``u(t0 + s) = u0 + (u1 - u0) s / h``:
    ``z(h) = Phi z(0) + G0 u0 + G1 (u1 - u0)`` with ``Phi = exp(A h)``,
    ``G0 = h phi1(A h) B``, ``G1 = h phi2(A h) B`` (``phi_j(M) = sum M^n / (n + j)!``).

    Computed by scaling and squaring of the Taylor series (valid for any sign of the
    discriminant, including ``k = 0`` and ``c = 0``) and cached per argument tuple.

    Returns
    -------
    tuple
        ``(phi00, phi01, phi10, phi11, g0_x, g0_v, g1_x, g1_v)``
    """
    h = step_s
    a10 = -stiffness_n_per_m / mass_kg
    a11 = -damping_n_s_per_m / mass_kg
    norm = max(h, (abs(a10) + abs(a11)) * h)
    j = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    hs = h / (1 << j)
    m = (0.0, hs, a10 * hs, a11 * hs)
    term = (1.0, 0.0, 0.0, 1.0)
    phi = [1.0, 0.0, 0.0, 1.0]
    # Only the second columns of phi1 and phi2 are needed (B = (0, 1/m)).
    p1 = [0.0, 1.0]
    p2 = [0.0, 0.5]
    n = 0
    while True:
        n += 1
        term = _mm(term, m)
        term = (term[0] / n, term[1] / n, term[2] / n, term[3] / n)
        for i in range(4):
            phi[i] += term[i]
        w1 = 1.0 / (n + 1)
        w2 = w1 / (n + 2)
        p1[0] += term[1] * w1
        p1[1] += term[3] * w1
        p2[0] += term[1] * w2
        p2[1] += term[3] * w2
        if max(abs(term[0]), abs(term[1]), abs(term[2]), abs(term[3])) < 1e-20 or n > 40:
            break
    b = hs / mass_kg
    g0x, g0v = p1[0] * b, p1[1] * b
    g1x, g1v = p2[0] * b, p2[1] * b
    f = (phi[0], phi[1], phi[2], phi[3])
    for _ in range(j):
        # Doubling: G1(2h) = (Phi G1 + G0 + G1) / 2, G0(2h) = Phi G0 + G0, Phi(2h) = Phi^2.
        n1x = 0.5 * (f[0] * g1x + f[1] * g1v + g0x + g1x)
        n1v = 0.5 * (f[2] * g1x + f[3] * g1v + g0v + g1v)
        n0x = f[0] * g0x + f[1] * g0v + g0x
        n0v = f[2] * g0x + f[3] * g0v + g0v
        g1x, g1v, g0x, g0v = n1x, n1v, n0x, n0v
        f = _mm(f, f)
    return (f[0], f[1], f[2], f[3], g0x, g0v, g1x, g1v)


def _step_key(step_s: float) -> float:
    # Quantise step lengths to 1 ps so float noise in t1 - t0 reuses cached coefficients.
    return round(step_s * 1e12) * 1e-12


# --------------------------------------------------------------------------- integration


def advance(
    state: PlantState,
    params: PlantParams,
    drive: Drive,
    pilot: PilotForce,
    t0_s: float,
    t1_s: float,
) -> PlantState:
    """Integrate one axis from ``t0_s`` to ``t1_s`` under a constant ``drive``.

    The interval is cut into equal inner steps no longer than ``params.inner_step_s``
    (and at the pilot input's discontinuities). With ``ideal_continuous``, no friction,
    no fade and a constant pilot force, the whole interval is one exact step when the
    dead-band/stop regime and the limits do not change across it.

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

    Returns
    -------
    PlantState
        State at ``t1_s``.
    """
    span = t1_s - t0_s
    if span <= 0.0:
        return state
    friction_on = params.friction_n > 0.0 or params.breakout_n > 0.0
    fading = drive.fading(t0_s, t1_s)
    if (params.ideal_continuous and not friction_on and not fading
            and pilot.constant_between(t0_s, t1_s)):
        whole = _exact_interval(state, params, drive, pilot.force_n(t0_s), t0_s, t1_s)
        if whole is not None:
            return whole
    h_inner = params.inner_step_s
    n = max(1, math.ceil(span / h_inner - 1e-6))
    if (not friction_on and not fading and not params.ideal_continuous and not state.stuck
            and params.slew_limit_n_per_s == math.inf):
        fast = _held_law_interval(state, params, drive, pilot, t0_s, t1_s, n)
        if fast is not None:
            return fast
    cuts = pilot.breaks(t0_s, t1_s)
    if cuts:
        grid = sorted({t0_s + span * i / n for i in range(n + 1)} | set(cuts))
        grid = [t for t in grid if t0_s <= t <= t1_s]
    else:
        grid = [t0_s + span * i / n for i in range(n + 1)]
        grid[-1] = t1_s
    return _integrate(state, params, drive, pilot, grid, friction_on, fading, bool(cuts))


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
    ks, fs = _stop_regime(params, x)
    co = discretise(params.mass_kg, params.hardware_damping_n_s_per_m + c, k + ks,
                    _step_key(t1 - t0))
    u = fp - f - fs
    x1 = co[0] * x + co[1] * v + co[4] * u
    v1 = co[2] * x + co[3] * v + co[5] * u
    if drive.coefficients(x1, t1, dbm) != (k, c, f) or _stop_regime(params, x1) != (ks, fs):
        return None
    if abs(x1) > travel and abs(x) <= travel:
        return None
    f_end = k * x1 + c * v1 + f
    if abs(f_end) > params.force_limit_n:
        return None
    if abs(f_end - f_start) > params.slew_limit_n_per_s * (t1 - t0):
        return None
    return PlantState(x1, v1, f_end, False, t1)


_MapKey = tuple[float, float, float, float, float, int]
_MAPS: dict[_MapKey, tuple[float, ...]] = {}
_SEEN: set[_MapKey] = set()
_MAPS_LIMIT = 4096
MAPS_GENERATION = [0]
"""Bumped whenever the map cache is cleared: a copy of a map taken with :func:`held_law_map`
is what :func:`_sample_map` returns for its key as long as this has not changed."""


def _sample_map(
    mass_kg: float, damping_n_s_per_m: float, k: float, c: float, step_s: float, n: int
) -> tuple[float, ...] | None:
    """``n`` inner steps of the sampled-and-held law ``k x + c x' + f`` as one affine map.

    One inner step of :func:`_integrate` away from the stops, with the law force
    below its limit, is ``z' = Phi z + G0 (F_p - k x - c x' - f)`` (the law sampled
    at the start of the step and held, constant pilot force): ``z' = A z + g u``
    with ``A = Phi - G0 [k c]``, ``g = G0`` and ``u = F_p - f``. Over ``i`` steps
    ``z_i = A^i z_0 + S_i g u`` with ``S_i = I + A + ... + A^(i-1)``.

    Cached; ``None`` the first time a law is seen (built on its second use, so a
    law that changes every sample costs nothing extra).

    Returns
    -------
    tuple or None
        ``A^n`` (4), ``S_n g`` (2), ``A^(n-1)`` (4), ``S_(n-1) g`` (2), then bounds
        over the step starts ``i = 0 .. n-1``: ``max |A^i[0, 0]|``, ``max |A^i[0, 1]|``,
        ``max |(S_i g)[0]|`` (position) and the same three for the law force's
        variable part ``k x_i + c x'_i`` -- so ``|x_i| <= b0 |x| + b1 |x'| + b2 |u|``.
    """
    key = (mass_kg, damping_n_s_per_m, k, c, step_s, n)
    got = _MAPS.get(key)
    if got is not None:
        return got
    if key not in _SEEN:
        # a law seen once (a gradient that changes every frame) is cheaper on the loop
        if len(_SEEN) >= _MAPS_LIMIT:
            _SEEN.clear()
        _SEEN.add(key)
        return None
    co = discretise(mass_kg, damping_n_s_per_m, 0.0, step_s)
    g0, g1 = co[4], co[5]
    a00, a01 = co[0] - g0 * k, co[1] - g0 * c
    a10, a11 = co[2] - g1 * k, co[3] - g1 * c
    p00, p01, p10, p11 = 1.0, 0.0, 0.0, 1.0
    s0 = s1 = 0.0
    bx0 = bx1 = bxs = bf0 = bf1 = bfs = 0.0
    prev = (p00, p01, p10, p11, s0, s1)
    for _ in range(n):
        # running maxima of the magnitudes (max(b, |q|), written out: no calls)
        q = p00 if p00 >= 0.0 else -p00
        if q > bx0:
            bx0 = q
        q = p01 if p01 >= 0.0 else -p01
        if q > bx1:
            bx1 = q
        q = s0 if s0 >= 0.0 else -s0
        if q > bxs:
            bxs = q
        q = k * p00 + c * p10
        q = q if q >= 0.0 else -q
        if q > bf0:
            bf0 = q
        q = k * p01 + c * p11
        q = q if q >= 0.0 else -q
        if q > bf1:
            bf1 = q
        q = k * s0 + c * s1
        q = q if q >= 0.0 else -q
        if q > bfs:
            bfs = q
        prev = (p00, p01, p10, p11, s0, s1)
        p00, p01, p10, p11 = (a00 * p00 + a01 * p10, a00 * p01 + a01 * p11,
                              a10 * p00 + a11 * p10, a10 * p01 + a11 * p11)
        s0, s1 = a00 * s0 + a01 * s1 + g0, a10 * s0 + a11 * s1 + g1
    out = (p00, p01, p10, p11, s0, s1, *prev, bx0, bx1, bxs, bf0, bf1, bfs)
    if len(_MAPS) >= _MAPS_LIMIT:
        _MAPS.clear()
        MAPS_GENERATION[0] += 1
    _MAPS[key] = out
    return out


def reset_map_cache() -> None:
    """Forget every held-law map (and which laws were seen once).

    :func:`advance` integrates the first sample of a new law step by step and the
    later ones with the cached closed form (equal up to rounding), so a run's last
    bits depend on the laws seen earlier in the process; two runs compared bit for
    bit start from here.
    """
    _MAPS.clear()
    _SEEN.clear()
    MAPS_GENERATION[0] += 1


def held_law_map(
    mass_kg: float, damping_n_s_per_m: float, k: float, c: float, span_s: float, n: int
) -> tuple[float, ...] | None:
    """The cached map :func:`_held_law_interval` uses for ``n`` inner steps over ``span_s``
    (see :func:`_sample_map`), or ``None`` if it is not built yet.

    A pure look-up with no side effect on the cache (unlike :func:`_sample_map`, which
    counts a first use), for callers that run the same closed form inline and must
    leave the cache exactly as :func:`advance` alone would.
    """
    return _MAPS.get((mass_kg, damping_n_s_per_m, k, c, _step_key(span_s / n), n))


def _held_law_interval(
    state: PlantState, params: PlantParams, drive: Drive, pilot: PilotForce,
    t0: float, t1: float, n: int,
) -> PlantState | None:
    """The ``n`` inner steps of :func:`_integrate` in closed form (brief section 7's
    inner servo loop, sampled and held), or ``None`` where an event may occur.

    Valid, and then equal to the step-by-step loop up to rounding, when nothing
    changes between the inner steps: no friction, fade, slew limit or dead band
    (checked by the caller and here), a pilot force constant on ``[t0, t1]``, and
    at every inner step start the stick inside the travel and the law force
    inside its limit -- both guaranteed by the bounds of :func:`_sample_map`
    (conservative; anything closer falls back to the loop).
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
    mp = _sample_map(params.mass_kg, params.hardware_damping_n_s_per_m, k, c,
                     _step_key((t1 - t0) / n), n)
    if mp is None:
        return None
    x, v = state.position_m, state.velocity_m_per_s
    u = fp - f
    ax, av, au = abs(x), abs(v), abs(u)
    if mp[12] * ax + mp[13] * av + mp[14] * au > params.travel_m * (1.0 - 1e-9):
        return None
    if abs(f) + mp[15] * ax + mp[16] * av + mp[17] * au > params.force_limit_n * (1.0 - 1e-9):
        return None
    x1 = mp[0] * x + mp[1] * v + mp[4] * u
    v1 = mp[2] * x + mp[3] * v + mp[5] * u
    if k == 0.0 and c == 0.0:
        f_last = f
    else:
        xl = mp[6] * x + mp[7] * v + mp[10] * u
        vl = mp[8] * x + mp[9] * v + mp[11] * u
        f_last = k * xl + c * vl + f
    return PlantState(x1, v1, f_last, False, t1)


def _stop_regime(params: PlantParams, x: float) -> tuple[float, float]:
    """``(k_stop, f_stop)`` with ``F_stop = k_stop x + f_stop`` in the regime of ``x``."""
    if x > params.travel_m:
        ks = params.stop_gradient_n_per_m
        return ks, -ks * params.travel_m
    if x < -params.travel_m:
        ks = params.stop_gradient_n_per_m
        return ks, ks * params.travel_m
    return 0.0, 0.0


def _integrate(
    state: PlantState,
    params: PlantParams,
    drive: Drive,
    pilot: PilotForce,
    grid: list[float],
    friction_on: bool,
    fading: bool,
    split: bool,
) -> PlantState:
    m = params.mass_kg
    chw = params.hardware_damping_n_s_per_m
    dbm = params.dead_band_m
    travel = params.travel_m
    kstop = params.stop_gradient_n_per_m
    lim = params.force_limit_n
    slew = params.slew_limit_n_per_s
    slew_on = not math.isinf(slew)
    ideal = params.ideal_continuous and not fading
    mu = params.friction_n
    static = params.static_friction_n
    # A law without dead band and without fade has the same coefficients everywhere.
    has_db = dbm > 0.0 and (drive.target.dead_band or drive.start.dead_band)
    fixed = None if (fading or has_db) else drive.coefficients(0.0, grid[-1], dbm)
    # A fade without dead band: Drive.coefficients inline (the same floats), from the
    # two laws' x-independent coefficients.
    blend = fading and not has_db
    tk = tc = tf = sk = sc = sf = 0.0
    if blend:
        tk, tc, tf = drive.target.coefficients(0.0, dbm)
        sk, sc, sf = drive.start.coefficients(0.0, dbm)
    fade_t0, fade_s = drive.fade_start_s, drive.fade_s
    if not (friction_on or split or ideal or slew_on or has_db or state.stuck):
        return _integrate_plain(state, params, pilot, grid, fixed, (tk, tc, tf, sk, sc, sf),
                                fade_t0, fade_s)

    x, v = state.position_m, state.velocity_m_per_s
    fprev = state.law_force_n
    stuck = state.stuck
    last_key: tuple[float, float, float] | None = None
    co = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    ta = grid[0]
    fa = pilot.force_n(ta)
    # Without discontinuities the left limit is the value: one pilot call per step.
    left = pilot.left_force_n if split else pilot.force_n
    for tb in grid[1:]:
        h = tb - ta
        fb = left(tb)
        if fixed is not None:
            k, c, f = fixed
        elif blend:
            # Drive.alpha (fade_s > 0 while fading) and _smoothstep
            w = (0.5 * (ta + tb) - fade_t0) / fade_s
            a = 0.0 if w <= 0.0 else 1.0 if w >= 1.0 else w * w * (3.0 - 2.0 * w)
            if a >= 1.0:
                k, c, f = tk, tc, tf
            else:
                k, c, f = sk + a * (tk - sk), sc + a * (tc - sc), sf + a * (tf - sf)
        else:
            k, c, f = drive.coefficients(x, 0.5 * (ta + tb), dbm)
        if x > travel:
            ks, fs = kstop, -kstop * travel
        elif x < -travel:
            ks, fs = kstop, kstop * travel
        else:
            ks = fs = 0.0
        vs = 0.0 if stuck else v
        f_start = k * x + c * vs + f
        exact = ideal and -lim <= f_start <= lim and (
            not slew_on or abs(f_start - fprev) <= 1e-9)
        for _attempt in range(2):
            if exact:
                ke, ce, uc, f_applied = k + ks, chw + c, -(f + fs), f_start
            else:
                f_applied = f_start
                if slew_on:
                    f_applied = _limit(params, f_start, fprev, h)
                elif f_applied > lim:
                    f_applied = lim
                elif f_applied < -lim:
                    f_applied = -lim
                ke, ce, uc = ks, chw, -(f_applied + fs)
            s = 0.0
            if friction_on:
                if stuck or v == 0.0:
                    # At rest: static friction holds up to the breakout.
                    fnet = fa - f_applied - (ks * x + fs)
                    if abs(fnet) <= static:
                        stuck = True
                        break  # stays put; x, v unchanged
                    stuck = False
                    s = 1.0 if fnet > 0.0 else -1.0
                else:
                    s = 1.0 if v > 0.0 else -1.0
                uc -= s * mu
            key = (ce, ke, h)
            if key != last_key:
                co = discretise(m, ce, ke, _step_key(h))
                last_key = key
            ua = fa + uc
            du = fb - fa
            x1 = co[0] * x + co[1] * v + co[4] * ua + co[6] * du
            v1 = co[2] * x + co[3] * v + co[5] * ua + co[7] * du
            if exact:
                f_end = k * x1 + c * v1 + f
                if not (-lim <= f_end <= lim) or (slew_on and abs(f_end - f_start) > slew * h):
                    exact = False
                    continue  # a limit binds inside the step: redo it sampled-and-held
                f_applied = f_end
            if s != 0.0 and v1 * s <= 0.0:
                # Velocity reached zero inside the step: stick if the net force is too weak.
                v1 = 0.0
                if exact:
                    f_applied = k * x1 + f
                fnet = fb - f_applied - stop_force(params, x1)
                if abs(fnet) <= static:
                    stuck = True
            x, v = x1, v1
            break
        fprev = f_applied
        if stuck:
            v = 0.0
        ta = tb
        fa = pilot.force_n(tb) if split else fb
    return PlantState(x, v, fprev, stuck, grid[-1])


def _integrate_plain(
    state: PlantState, params: PlantParams, pilot: PilotForce, grid: list[float],
    fixed: tuple[float, float, float] | None, laws: tuple[float, float, float, float, float, float],
    fade_t0: float, fade_s: float,
) -> PlantState:
    """:func:`_integrate` where it is the plain sampled-and-held loop: no friction, no
    slew limit, no dead band, not ideal, no pilot break, not stuck (every step its
    ``exact = False`` branch). The same operations in the same order, the same floats;
    ``fixed`` the held coefficients, else the fade's target and start ``laws``."""
    m = params.mass_kg
    chw = params.hardware_damping_n_s_per_m
    travel = params.travel_m
    kstop = params.stop_gradient_n_per_m
    lim = params.force_limit_n
    tk, tc, tf, sk, sc, sf = laws
    x, v = state.position_m, state.velocity_m_per_s
    fprev = state.law_force_n
    last_ke = last_key = 0.0
    first = True
    co = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    ta = grid[0]
    # a pilot input flat over the whole grid (flat_span's promise): the same value at
    # every step, no call
    span = flat_span(pilot, ta)
    flat = span is not None and grid[-1] < span[1]
    fa = span[0] if span is not None and flat else pilot.force_n(ta)
    force_n = pilot.force_n
    k = c = f = 0.0
    if fixed is not None:
        k, c, f = fixed
    for tb in grid[1:]:
        h = tb - ta
        fb = fa if flat else force_n(tb)
        if fixed is None:
            # Drive.alpha (fade_s > 0 while fading) and _smoothstep
            w = (0.5 * (ta + tb) - fade_t0) / fade_s
            a = 0.0 if w <= 0.0 else 1.0 if w >= 1.0 else w * w * (3.0 - 2.0 * w)
            if a >= 1.0:
                k, c, f = tk, tc, tf
            else:
                k, c, f = sk + a * (tk - sk), sc + a * (tc - sc), sf + a * (tf - sf)
        if x > travel:
            ks, fs = kstop, -kstop * travel
        elif x < -travel:
            ks, fs = kstop, kstop * travel
        else:
            ks = fs = 0.0
        f_applied = k * x + c * v + f
        if f_applied > lim:
            f_applied = lim
        elif f_applied < -lim:
            f_applied = -lim
        # _integrate's key is (chw, ks, h); discretise is a pure function of the quantised
        # step, so a step equal after quantisation gets the same coefficients
        key = round(h * 1e12) * 1e-12  # _step_key
        if first or ks != last_ke or key != last_key:
            co = discretise(m, chw, ks, key)
            last_ke, last_key, first = ks, key, False
        ua = fa + -(f_applied + fs)
        du = fb - fa
        x, v = (co[0] * x + co[1] * v + co[4] * ua + co[6] * du,
                co[2] * x + co[3] * v + co[5] * ua + co[7] * du)
        fprev = f_applied
        ta = tb
        fa = fb
    return PlantState(x, v, fprev, False, grid[-1])
