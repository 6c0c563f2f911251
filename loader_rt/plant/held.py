"""A held law between two events, in closed form (brief section 7's inner servo loop).

Away from the stops, with the law force below its limit, no friction, fade, slew
limit or dead band, and a constant pilot force, one inner step of the loader is
``z' = Phi z + G0 (F_p - k x - c x' - f)`` (the law ``k x + c x' + f`` sampled at
the start of the step and held): ``z' = A z + g u`` with ``A = Phi - G0 [k c]``,
``g = G0`` and ``u = F_p - f``. Over ``i`` steps ``z_i = A^i z_0 + S_i g u`` with
``S_i = I + A + ... + A^(i-1)``. A :class:`HeldMap` is that map for ``n`` steps,
with bounds that say when it applies; a :class:`HeldSegment` is one settled law
with a flat pilot force, which :meth:`~HeldSegment.step` s a state by one loader
sample where the map's bounds hold.

Pure: the maps are a function of their key only, so :class:`HeldMaps` (the cache a
loader owns) changes no result, only how often a map is built.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from loader_rt.plant.discrete import discretise, inner_steps, step_key
from loader_rt.plant.hardware import PlantParams

__all__ = ["HeldMap", "HeldMaps", "HeldSample", "HeldSegment", "bounds_inside", "held_map"]

_INSIDE = 1.0 - 1e-9
"""The bounds must hold with this margin (conservative; closer cases take the loop)."""


class HeldMap(NamedTuple):
    """``n`` held-law inner steps as one affine map of ``(x, x', u)``, and its bounds."""

    xx: float
    """``A^n``: new position from the position..."""
    xv: float
    vx: float
    vv: float
    xu: float
    """``S_n g``: ... and from ``u = F_p - f``."""
    vu: float
    last_xx: float
    """``A^(n-1)`` and ``S_(n-1) g``: the state at the start of the last inner step."""
    last_xv: float
    last_vx: float
    last_vv: float
    last_xu: float
    last_vu: float
    bound_xx: float
    """Over the step starts and the end, ``i = 0 .. n``: ``|x_i| <= bound_xx |x| + bound_xv
    |x'| + bound_xu |u|``, and the same for the law's variable part ``k x_i + c x'_i``."""
    bound_xv: float
    bound_xu: float
    bound_fx: float
    bound_fv: float
    bound_fu: float


def held_map(mass_kg: float, damping_n_s_per_m: float, k: float, c: float, step_s: float,
             n: int) -> HeldMap:
    """The :class:`HeldMap` of ``n`` inner steps of ``step_s`` of the law ``k x + c x' + f``
    on a stick of ``mass_kg`` and hardware damping ``damping_n_s_per_m``."""
    co = discretise(mass_kg, damping_n_s_per_m, 0.0, step_s)
    g0, g1 = co[4], co[5]
    a00, a01 = co[0] - g0 * k, co[1] - g0 * c
    a10, a11 = co[2] - g1 * k, co[3] - g1 * c
    p00, p01, p10, p11 = 1.0, 0.0, 0.0, 1.0
    s0 = s1 = 0.0
    bx0 = bx1 = bxs = bf0 = bf1 = bfs = 0.0
    prev = (p00, p01, p10, p11, s0, s1)
    for i in range(n + 1):
        # running maxima of the magnitudes (max(b, abs(q)) written out: no calls)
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
        if i == n:
            break  # (the bounds cover the end state too)
        prev = (p00, p01, p10, p11, s0, s1)
        p00, p01, p10, p11 = (a00 * p00 + a01 * p10, a00 * p01 + a01 * p11,
                              a10 * p00 + a11 * p10, a10 * p01 + a11 * p11)
        s0, s1 = a00 * s0 + a01 * s1 + g0, a10 * s0 + a11 * s1 + g1
    return HeldMap(p00, p01, p10, p11, s0, s1, *prev, bx0, bx1, bxs, bf0, bf1, bfs)


class HeldMaps:
    """The held-law maps a loader has built, by key (at most ``limit``; cleared when
    full). Built on first use: a map is a function of its key, so the cache moves no
    result, whatever ran before in the process."""

    __slots__ = ("_maps", "limit")

    def __init__(self, limit: int = 4096) -> None:
        self.limit = limit
        self._maps: dict[tuple[float, float, float, float, float, int], HeldMap] = {}

    def __len__(self) -> int:
        return len(self._maps)

    def get(self, params: PlantParams, k: float, c: float, span_s: float) -> HeldMap:
        """The map of the law ``(k, c)`` over a loader sample of ``span_s`` (its inner
        steps as :func:`~loader_rt.plant.dynamics.advance` cuts them)."""
        n = inner_steps(span_s, params.inner_step_s)
        key = (params.mass_kg, params.hardware_damping_n_s_per_m, k, c, step_key(span_s / n), n)
        mp = self._maps.get(key)
        if mp is None:
            if len(self._maps) >= self.limit:
                self._maps.clear()
            mp = self._maps[key] = held_map(*key)
        return mp


def bounds_inside(params: PlantParams) -> tuple[float, float]:
    """``(travel, force limit)`` less the margin the map bounds are checked with."""
    return params.travel_m * _INSIDE, params.force_limit_n * _INSIDE


class HeldSample(NamedTuple):
    """A :class:`HeldSegment`'s closed form over one sample span, with its constants bound
    (the one spelling of it: :meth:`HeldSegment.step` and the loader's fast path call
    these)."""

    step: Callable[[float, float], tuple[float, float, float] | None]
    """``(x, x') -> (x, x', the loader's force at the new state)`` one sample later, or
    ``None`` where the map's bounds do not hold (:meth:`HeldSegment.step`)."""
    law: Callable[[float, float], float]
    """``(x, x')`` at the sample's start ``->`` the law force over its last inner step."""


class HeldSegment:
    """One settled law ``k x + c x' + f`` with the pilot force flat at ``pilot_n`` on
    ``[from_s, to_s)``: the loader samples in it step by :class:`HeldMap` s.

    :meth:`step` is the closed form of one sample, with the test of the map's bounds
    (maps kept per sample span: spans differ in their last bits); :meth:`sample` is that
    closed form for one span, bound once.
    """

    __slots__ = ("_by_map", "_maps", "c", "f", "from_s", "k", "limit_in", "params", "pilot_n",
                 "spans", "to_s", "travel_in", "u")

    def __init__(self, params: PlantParams, maps: HeldMaps, k: float, c: float, f: float,
                 pilot_n: float, from_s: float = -math.inf, to_s: float = math.inf) -> None:
        self.params, self._maps = params, maps
        self.k, self.c, self.f = k, c, f
        self.pilot_n, self.u = pilot_n, pilot_n - f
        self.from_s, self.to_s = from_s, to_s
        self.travel_in, self.limit_in = bounds_inside(params)
        self.spans: dict[float, HeldSample] = {}
        """The :class:`HeldSample` s found so far, by span (at most 256; :meth:`sample`)."""
        self._by_map: dict[int, tuple[HeldMap, HeldSample]] = {}
        """The :class:`HeldSample` made of each map (spans one map serves share it)."""

    def covers(self, t0: float, t1: float) -> bool:
        """The segment holds on ``[t0, t1]`` (law settled, pilot flat)."""
        return self.from_s <= t0 and t1 < self.to_s

    def map(self, span_s: float) -> HeldMap:
        """The map of a sample of ``span_s``."""
        return self._maps.get(self.params, self.k, self.c, span_s)

    def sample(self, span_s: float) -> HeldSample:
        """The closed form of a sample of ``span_s``: the map with this segment's constants
        folded in (``u`` times its input column, the bounds' constant terms), each
        computed as the plain formula would, bound in two small functions."""
        got = self.spans.get(span_s)
        if got is not None:
            return got
        mp = self.map(span_s)
        made = self._by_map.get(id(mp))
        if made is not None and made[0] is mp:  # a span that differs in its last bits only
            got = made[1]
        else:
            got = self._bind(mp)
            if len(self._by_map) >= 64:
                self._by_map.clear()
            self._by_map[id(mp)] = (mp, got)
        if len(self.spans) >= 256:
            self.spans.clear()
        self.spans[span_s] = got
        return got

    def _bind(self, mp: HeldMap) -> HeldSample:
        """:meth:`sample`'s closed form of the map ``mp``."""
        k, c, f, u, au = self.k, self.c, self.f, self.u, abs(self.u)
        xx, xv, xu_u, vx, vv, vu_u = mp.xx, mp.xv, mp.xu * u, mp.vx, mp.vv, mp.vu * u
        bxx, bxv, bxu_au, travel_in = mp.bound_xx, mp.bound_xv, mp.bound_xu * au, self.travel_in
        af, bfx, bfv, bfu_au = abs(f), mp.bound_fx, mp.bound_fv, mp.bound_fu * au
        limit_in = self.limit_in

        def step(x: float, v: float) -> tuple[float, float, float] | None:
            ax = x if x >= 0.0 else -x
            av = v if v >= 0.0 else -v
            if (bxx * ax + bxv * av + bxu_au > travel_in
                    or af + bfx * ax + bfv * av + bfu_au > limit_in):
                return None
            x1 = xx * x + xv * v + xu_u
            v1 = vx * x + vv * v + vu_u
            # the servo's output from the new state on (law_force with no slew limit; the
            # bounds keep it inside the limit and the stick inside the travel: + 0.0 is
            # the stop force there, and makes -0.0 the 0.0 the other paths give)
            return x1, v1, k * x1 + c * v1 + f + 0.0

        if k == 0.0 and c == 0.0:
            def law(x: float, v: float) -> float:
                return f
        else:
            lxx, lxv, lxu_u = mp.last_xx, mp.last_xv, mp.last_xu * u
            lvx, lvv, lvu_u = mp.last_vx, mp.last_vv, mp.last_vu * u

            def law(x: float, v: float) -> float:
                return k * (lxx * x + lxv * v + lxu_u) + c * (lvx * x + lvv * v + lvu_u) + f

        return HeldSample(step, law)

    def step(self, span_s: float, x: float, v: float) -> tuple[float, float, float, float] | None:
        """One sample of ``span_s`` from ``(x, v)`` by the map: ``(x, x', the law force over
        the last inner step, the loader's force at the new state)``, or ``None`` where the
        map's bounds do not hold (the stick inside the travel and the law force inside
        its limit at every inner step start and at the end, with a margin): the loop
        decides there. Where they hold, the force limit (:func:`clamp`) and the end stops
        (:func:`stop_force`) do not act: the force is the law's."""
        held = self.sample(span_s)
        got = held.step(x, v)
        if got is None:
            return None
        x1, v1, force = got
        return x1, v1, held.law(x, v), force
