"""One loaded axis of the virtual loader: its plant state as plain floats, and the
closed forms of :func:`~loader_rt.plant.dynamics.advance` and
:func:`~loader_rt.plant.dynamics.law_force` run inline when every condition they
check holds (bit for bit the same floats; else they are called).

Pure: no bus, no codec, no clock (:mod:`loader_rt.plant.node` puts it on a bus).
"""

from __future__ import annotations

import math

from loader_rt.messages import Axis
from loader_rt.plant.dynamics import (
    MAPS_GENERATION,
    Drive,
    PilotForce,
    PlantParams,
    PlantState,
    advance,
    flat_span,
    held_law_map,
    law_force,
)
from loader_rt.plant.supervisor import AxisSupervisor

__all__ = ["AxisPlant"]


class AxisPlant:
    """One loaded axis: hardware, supervisor, pilot, and the plant state as floats.

    The state lives in plain floats (``x``, ``v``, ``law``, ``stuck``, ``t``) so the
    lean paths (:meth:`advance`, :meth:`loader_rt.plant.node.VirtualLoader.run_samples`) create no object
    per sample;
    :attr:`state` builds the :class:`PlantState` when somebody asks for it. The
    ``d_*``, ``p_*`` and ``m_*`` slots cache what does not change between two
    commands: the drive's coefficients, the pilot's flat span, the held-law map.
    """

    __slots__ = (
        "_state",
        "axis",
        "c",
        "d_coeffs",
        "d_drive",
        "d_settled_s",
        "f",
        "force_n",
        "k",
        "kstop",
        "law",
        "lean_advance",
        "lean_law",
        "lim",
        "lim_in",
        "m_gen",
        "m_map",
        "m_maps",
        "m_span",
        "p_from",
        "p_pilot",
        "p_to",
        "p_value",
        "params",
        "pilot",
        "stuck",
        "sup",
        "t",
        "travel",
        "travel_in",
        "tx_id",
        "v",
        "x",
    )

    _state: PlantState | None
    x: float
    v: float
    law: float
    stuck: bool
    t: float

    def __init__(self, axis: Axis, params: PlantParams, sup: AxisSupervisor,
                 pilot: PilotForce, tx_id: int, *, lean: bool = True) -> None:
        self.axis = axis
        self.params = params
        self.sup = sup
        self.pilot = pilot
        self.state = PlantState()
        self.force_n = 0.0
        self.tx_id = tx_id
        p = params
        # what advance() and law_force() do in closed form needs these (else: general path)
        self.lean_law = lean and p.slew_limit_n_per_s == math.inf
        self.lean_advance = (self.lean_law and not p.ideal_continuous
                             and not (p.friction_n > 0.0 or p.breakout_n > 0.0))
        self.travel, self.kstop, self.lim = p.travel_m, p.stop_gradient_n_per_m, p.force_limit_n
        self.travel_in = p.travel_m * (1.0 - 1e-9)  # the bounds _held_law_interval checks
        self.lim_in = p.force_limit_n * (1.0 - 1e-9)
        self.d_drive: Drive | None = None
        self.d_coeffs = False
        self.d_settled_s = math.inf
        self.k = self.c = self.f = 0.0
        self.m_span = math.nan
        self.m_map: tuple[float, ...] | None = None
        self.m_maps: dict[float, tuple[float, ...]] = {}
        """Held-law maps by sample span (the span varies in its last bits; same map)."""
        self.m_gen = -1
        self.p_pilot: PilotForce | None = None
        self.p_from = math.inf
        self.p_to = -math.inf
        self.p_value = 0.0

    @property
    def state(self) -> PlantState:
        s = self._state
        if s is None:
            s = self._state = PlantState(self.x, self.v, self.law, self.stuck, self.t)
        return s

    @state.setter
    def state(self, s: PlantState) -> None:
        self._state = s
        self.x, self.v, self.law = s.position_m, s.velocity_m_per_s, s.law_force_n
        self.stuck, self.t = s.stuck, s.time_s

    def set_drive(self, drive: Drive) -> None:
        """Cache what ``drive`` renders once its fade is over (coefficients, map)."""
        self.d_drive = drive
        k_was, c_was = self.k, self.c
        dbm = self.params.dead_band_m
        # a dead band makes the coefficients depend on x: general path (as advance does)
        self.d_coeffs = not (dbm > 0.0 and (drive.target.dead_band or drive.start.dead_band))
        if self.d_coeffs:
            self.k, self.c, self.f = drive.target.coefficients(0.0, dbm)
        self.d_settled_s = -math.inf if drive.fade_s <= 0.0 else math.inf
        if not self.d_coeffs or (self.k, self.c) != (k_was, c_was):
            self.m_span = math.nan  # the held-law map depends on k and c only
            self.m_map = None
            self.m_maps.clear()

    def settled(self, t_s: float) -> bool:
        """True if the drive is its target law from ``t_s`` on: no fade left in any
        interval starting at ``t_s`` and the blend weight exactly 1 at every later
        instant (both tests are monotone in ``t_s``, so the first success is cached)."""
        if t_s >= self.d_settled_s:
            return True
        d = self.d_drive
        assert d is not None
        if t_s >= d.fade_start_s + d.fade_s and (t_s - d.fade_start_s) / d.fade_s >= 1.0:
            self.d_settled_s = t_s
            return True
        return False

    def advance(self, t0: float, t1: float) -> None:
        """:func:`advance` of the state from ``t0`` to ``t1``, bit for bit: its closed-form
        held-law sample inline when every condition it checks holds, else the call."""
        gen = MAPS_GENERATION[0]  # (another axis's advance may have cleared the cache)
        sup_drive = self.sup.drive
        if sup_drive is not self.d_drive:
            self.set_drive(sup_drive)
        if (self.lean_advance and self.d_coeffs and not self.stuck
                and (t0 >= self.d_settled_s or self.settled(t0))):
            if not (self.pilot is self.p_pilot and self.p_from <= t0 and t1 < self.p_to):
                self._refresh_pilot(t0)
            if self.pilot is self.p_pilot and self.p_from <= t0 and t1 < self.p_to:
                span = t1 - t0
                mp = self.m_map
                if span != self.m_span or gen != self.m_gen or mp is None:
                    mp = self._map_for(span, gen)
                    if mp is None:  # not built yet: advance() counts its use
                        self.state = advance(self.state, self.params, sup_drive, self.pilot,
                                             t0, t1)
                        self._map_for(span, gen)
                        return
                if self.held_fits(mp):
                    self.held_step(mp, t1)
                    return
        self.state = advance(self.state, self.params, sup_drive, self.pilot, t0, t1)

    def held_fits(self, mp: tuple[float, ...]) -> bool:
        """The bounds ``_held_law_interval`` checks for the map ``mp`` from this state:
        the stick inside the travel and the law force inside its limit at every inner
        step (conservative; False: the general path decides)."""
        x, v, f = self.x, self.v, self.f
        ax, av, au = abs(x), abs(v), abs(self.p_value - f)
        return (mp[12] * ax + mp[13] * av + mp[14] * au <= self.travel_in
                and abs(f) + mp[15] * ax + mp[16] * av + mp[17] * au <= self.lim_in)

    def held_step(self, mp: tuple[float, ...], t1: float) -> None:
        """One sample of the held law by its map ``mp`` (``_held_law_interval``'s closed
        form, the same floats), to time ``t1``; only after :meth:`held_fits`."""
        x, v, k, c, f = self.x, self.v, self.k, self.c, self.f
        u = self.p_value - f
        self.x = mp[0] * x + mp[1] * v + mp[4] * u
        self.v = mp[2] * x + mp[3] * v + mp[5] * u
        if k == 0.0 and c == 0.0:
            self.law = f
        else:
            xl = mp[6] * x + mp[7] * v + mp[10] * u
            vl = mp[8] * x + mp[9] * v + mp[11] * u
            self.law = k * xl + c * vl + f
        self.t = t1
        self._state = None

    def _map_for(self, span: float, gen: int) -> tuple[float, ...] | None:
        """The held-law map of ``span`` if built (a pure look-up), made the current one."""
        maps = self.m_maps
        if gen != self.m_gen:  # the cache was cleared: none of ours is valid any more
            maps.clear()
            self.m_gen = gen
            self.m_span, self.m_map = math.nan, None
        mp = maps.get(span)
        if mp is None:
            p = self.params
            n = max(1, math.ceil(span / p.inner_step_s - 1e-6))
            mp = held_law_map(p.mass_kg, p.hardware_damping_n_s_per_m, self.k, self.c, span, n)
            if mp is None:
                return None
            if len(maps) >= 64:
                maps.clear()
            maps[span] = mp
        self.m_span, self.m_map = span, mp
        return mp

    def _refresh_pilot(self, t0: float) -> None:
        span = flat_span(self.pilot, t0)
        if span is None:
            self.p_pilot = None
        else:
            self.p_pilot, self.p_from = self.pilot, t0
            self.p_value, self.p_to = span

    def law_now(self, t: float) -> float:
        """:func:`law_force` at ``t`` (the state's own), bit for bit."""
        sup_drive = self.sup.drive
        if sup_drive is not self.d_drive:
            self.set_drive(sup_drive)
        if (self.lean_law and self.d_coeffs and not self.stuck
                and (t >= self.d_settled_s or self.settled(t))):
            # law_force with no slew limit: the law clipped to the force limit
            f_law = self.k * self.x + self.c * self.v + self.f
            lim = self.lim
            return lim if f_law > lim else -lim if f_law < -lim else f_law
        return law_force(self.state, self.params, sup_drive, t)

    def force_now(self, t: float) -> float:
        """The loader's force from ``t`` on: :meth:`law_now` plus :meth:`stop_force_n`."""
        f_law = self.law_now(t)
        x, travel = self.x, self.travel
        if x > travel:
            return f_law + self.kstop * (x - travel)
        if x < -travel:
            return f_law + self.kstop * (x + travel)
        return f_law + 0.0

    def stop_force_n(self) -> float:
        """:func:`stop_force` at the state's position."""
        x, travel = self.x, self.travel
        if x > travel:
            return self.kstop * (x - travel)
        if x < -travel:
            return self.kstop * (x + travel)
        return 0.0
