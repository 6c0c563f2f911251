"""One loaded axis of the virtual loader: the stick's dynamics and its supervisor.

The small interface a loader's sample path calls, whatever bus and protocol carry
its commands: :meth:`AxisPlant.advance` the stick over a sample, hand it a decoded
command (:meth:`~AxisPlant.command`) or a frame verdict, :meth:`~AxisPlant.finish`
the sample (watchdog, force). The state lives in plain floats; while the drive is
settled and the pilot force flat the axis holds a
:class:`~loader_rt.plant.held.HeldSegment` and steps by its closed form, else it
calls :func:`~loader_rt.plant.dynamics.advance` (the same floats either way: both
run the same functions). Pure: no bus, no codec, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from loader_rt.messages import Axis, CommandMode
from loader_rt.plant.dynamics import (
    Drive,
    PilotForce,
    PlantParams,
    PlantState,
    advance,
    flat_span,
    law_force_at,
    stop_force,
)
from loader_rt.plant.held import HeldMaps, HeldSegment
from loader_rt.plant.law import Coefficients
from loader_rt.plant.supervisor import AxisSupervisor, Command

__all__ = ["AxisPlant", "AxisReport"]


@dataclass(frozen=True, slots=True)
class AxisReport:
    """Plant state of one axis at the last sample (unquantised), for tests and logs."""

    axis: Axis
    time_s: float
    """Plant time (seconds since the time origin)."""
    position_m: float
    velocity_m_per_s: float
    force_n: float
    """Loader force applied from this sample on: law force (limited) plus end-stop force."""
    law_force_n: float
    stop_force_n: float
    stuck: bool
    engaged: bool
    mode: CommandMode
    fault: bool
    watchdog_latched: bool


class AxisPlant:
    """One loaded axis: hardware, supervisor, pilot, and the plant state as floats.

    Parameters
    ----------
    axis, params, sup, pilot
        The axis, its hardware, its supervisor and the pilot's force on it.
    maps
        The loader's held-law maps (shared by its axes).
    lean
        Step by the held segment where it applies (default); ``False``: always call
        :func:`~loader_rt.plant.dynamics.advance` and ``law_force`` (the reference).
    """

    __slots__ = ("_coeffs", "_drive", "_held_at", "_held_drive", "_seg", "_seg_pilot",
                 "_settled_s", "_state", "axis", "force_n", "law", "lean", "maps", "params",
                 "pilot", "stuck", "sup", "t", "v", "x")

    _state: PlantState | None
    x: float
    v: float
    law: float
    stuck: bool
    t: float

    def __init__(self, axis: Axis, params: PlantParams, sup: AxisSupervisor,
                 pilot: PilotForce, maps: HeldMaps, *, lean: bool = True) -> None:
        self.axis, self.params, self.sup, self.pilot, self.maps = axis, params, sup, pilot, maps
        self.state = PlantState()
        self.force_n = 0.0
        # the held segment's closed form needs these (what advance() checks)
        self.lean = (lean and params.slew_limit_n_per_s == math.inf
                     and not params.ideal_continuous and not params.friction_on)
        self._drive: Drive | None = None
        self._coeffs: Coefficients | None = None
        self._settled_s = math.inf
        self._seg: HeldSegment | None = None
        self._seg_pilot: PilotForce | None = None
        self._held_at = math.nan
        """The instant of the last held step, whose force stands while the drive is
        ``_held_drive`` (the segment's)."""
        self._held_drive: Drive | None = None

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
        self._held_at = math.nan

    # ------------------------------------------------------------------ the held law

    def _sync(self) -> Drive:
        """The supervisor's drive, with what it renders once settled cached."""
        drive = self.sup.drive
        if drive is not self._drive:
            self._drive = drive
            dbm = self.params.dead_band_m
            # a dead band makes the coefficients depend on x: no closed form
            banded = dbm > 0.0 and (drive.target.dead_band or drive.start.dead_band)
            self._coeffs = None if banded else drive.target.coefficients(0.0, dbm)
            self._settled_s = -math.inf if drive.fade_s <= 0.0 else math.inf
            self._seg = None
        return drive

    def _settled(self, drive: Drive, t_s: float) -> bool:
        """:meth:`Drive.settled` (monotone in ``t_s``: the first success is cached)."""
        if t_s >= self._settled_s:
            return True
        if drive.settled(t_s):
            self._settled_s = t_s
            return True
        return False

    def segment(self, t0: float, t1: float) -> HeldSegment | None:
        """The held segment that covers ``[t0, t1]`` (settled law, flat pilot force), or
        ``None`` where the closed form cannot apply (the general integrator decides)."""
        seg = self._seg
        if (seg is not None and self.sup.drive is self._drive and self._seg_pilot is self.pilot
                and not self.stuck and seg.covers(t0, t1)):
            return seg  # the segment in force (_sync would change nothing)
        if not self.lean or self.stuck:
            return None
        drive = self._sync()
        seg = self._seg
        if seg is not None and self._seg_pilot is self.pilot and seg.covers(t0, t1):
            return seg
        co = self._coeffs
        if co is None or not self._settled(drive, t0):
            return None
        span = flat_span(self.pilot, t0)
        if span is None or not t1 < span[1]:
            return None
        self._seg_pilot = self.pilot
        seg = self._seg = HeldSegment(self.params, self.maps, *co, span[0], t0, span[1])
        return seg

    def held_step(self, x1: float, v1: float, law_n: float, force_n: float, t1: float) -> None:
        """Take the state :meth:`HeldSegment.step` gave, at ``t1`` (its force is the
        loader's from ``t1`` on while the drive stays the segment's: :meth:`finish`)."""
        self.x, self.v, self.law, self.force_n, self.t = x1, v1, law_n, force_n, t1
        self._state = None
        self._held_at, self._held_drive = t1, self._drive

    # ------------------------------------------------------------------ the sample path

    def advance(self, t0: float, t1: float) -> None:
        """The stick from ``t0`` to ``t1`` under the drive in force (as
        :func:`~loader_rt.plant.dynamics.advance`, bit for bit)."""
        seg = self.segment(t0, t1)
        if seg is not None:
            x, v = self.x, self.v
            held = seg.sample(t1 - t0)
            got = held.step(x, v)
            if got is not None:
                self.held_step(got[0], got[1], held.law(x, v), got[2], t1)
                return
        self.state = advance(self.state, self.params, self.sup.drive, self.pilot, t0, t1,
                             self.maps)

    def law_now(self, t: float) -> float:
        """:func:`~loader_rt.plant.dynamics.law_force` at ``t`` (the state's own)."""
        return law_force_at(self.x, self.v, self.law, self.stuck, self.params, self.sup.drive, t)

    def force_now(self, t: float) -> float:
        """The loader's force from ``t`` on: :meth:`law_now` plus the end stop's."""
        return self.law_now(t) + stop_force(self.params, self.x)

    def command(self, msg: Command, t: float) -> None:
        """A decoded command, due at ``t``."""
        self.sup.command(msg, t, self.law_now(t), self.x, self.v)

    def frame_error(self, t: float) -> None:
        """A frame for this axis failed its E2E checks."""
        self.sup.frame_error(t, self.law_now(t), self.x, self.v)

    def foreign_sender(self, t: float, where: str) -> None:
        """A second sender speaks on ``where``."""
        self.sup.foreign_sender(t, self.law_now(t), where, self.x, self.v)

    def finish(self, t: float) -> float:
        """The end of a sample at ``t``: the watchdog, then the force from ``t`` on (a held
        step's own, :meth:`HeldSegment.step`, where it took the stick to ``t`` and the
        drive did not change since: it is :meth:`force_now` there)."""
        sup = self.sup
        if t >= sup.watchdog_due_s():  # (AxisSupervisor.watchdog_expired)
            sup.tick(t, self.law_now(t), self.x, self.v)
        if t == self._held_at and sup.drive is self._held_drive:
            return self.force_n
        self.force_n = force = self.force_now(t)
        return force

    def report(self, t: float) -> AxisReport:
        """The axis at ``t`` (its last sample), unquantised."""
        s, sup = self.state, self.sup
        f_law = self.law_now(t)
        f_stop = stop_force(self.params, s.position_m)
        return AxisReport(axis=self.axis, time_s=t, position_m=s.position_m,
                          velocity_m_per_s=s.velocity_m_per_s, force_n=f_law + f_stop,
                          law_force_n=f_law, stop_force_n=f_stop, stuck=s.stuck,
                          engaged=sup.engaged, mode=sup.mode, fault=sup.fault,
                          watchdog_latched=sup.latched)
