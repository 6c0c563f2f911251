"""mjbots moteus over CAN FD behind the wire seam (:class:`loader_rt.runtime.link.LoaderLink`).

One controller per axis (``[moteus.axes.*]``, :mod:`loader_rt.moteus.config`). The feel
computer is unchanged: the link maps its command onto position mode's scales
(:mod:`loader_rt.moteus.law`) and synthesises a :class:`~loader_rt.messages.LoaderState`
per axis from the controller's reply.

**Every frame**, per axis, exactly one CAN FD frame (extended id ``prefix << 16 |
0x8000 | source << 8 | id``, bit-rate switch), the command and the query together, so
the law changes atomically:

* engaged (after ENGAGE, until DISENGAGE): mode 10 with ``position = d x0 / s + zero``,
  ``velocity = 0``, ``kp_scale = K_rot / kp``, ``kd_scale = b_rot / kd``,
  ``feedforward_torque = -d F_ff s / 2 pi``, ``maximum_torque`` (the force limit's
  torque) and ``watchdog_timeout`` (the profile's), which also feeds the per-command
  watchdog; a frame without a law (waiting) repeats the last command. Legacy force
  commands are the same mode with both scales 0: a mode switch is bumpless;
* not engaged: the query alone (nothing is written: a controller latched in timeout
  or fault stays latched, so its reply keeps saying so);
* DISENGAGE (after the supervision's fade-out through the scales): mode 0 (stopped);
  REARM: mode 0 as well, the one command that clears a latched timeout (mode 11) or
  fault (mode 1); the supervision engages again once the reply says clear.

**The controller's word** is the reply to the last frame's query (so a state is at
most one frame and the bus latency old: the state timeout must exceed T): position,
velocity and the torque applied (the stick's force, :meth:`DriveScale.force`); engaged
= mode 10 after our ENGAGE; mode 11 is the watchdog latch, mode 1 a fault, its code
(register 0x00f) named in a :class:`~loader_rt.runtime.link.LinkNote`. moteus has no
E2E beyond the CAN FD CRC: ``integrity_ok`` stays True, freshness rests on the
reception stamps (a reply older than ``state_timeout_s`` is no state), and a frame on
our own command id (we never hear our own) is a second sender.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from loader_rt.bus import Bus
from loader_rt.config import Profile
from loader_rt.feel.supervision import Law
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState
from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import MoteusAxis, MoteusConfig
from loader_rt.moteus.law import ZERO_SCALES, Scales, scales
from loader_rt.rates import RatePlan
from loader_rt.runtime.drive_link import DriveLink
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.link import AxisCommand, AxisReception, HostStatus, LinkNote
from loader_rt.runtime.wire import FrameSink

RX_ERROR_KINDS = ("foreign", "stale", "flood_deferred", "error_frame", "malformed",
                  "not_fd", "recv_failed")
"""Keys of :attr:`MoteusLink.rx_errors`."""


class _Controller:
    """One axis's controller: what was sent, what it said."""

    def __init__(self, mo: MoteusAxis, rec: AxisReception, source: int,
                 max_torque_nm: float, watchdog_s: float) -> None:
        self.mo, self.rec = mo, rec
        self.cmd_id = p.arbitration_id(source, mo.id, prefix=mo.can_prefix)
        self.reply_id = p.arbitration_id(mo.id, source, prefix=mo.can_prefix, reply=False)
        self.max_torque_nm = max_torque_nm
        self.watchdog_s = watchdog_s
        self.engaged = False
        self.mode: CommandMode | None = None
        """The mode whose law the controller holds (it does not report it)."""
        self.last: bytes | None = None
        """The last position command (repeated in a frame without a law)."""
        self.scales = ZERO_SCALES
        self.reply: tuple[p.Status, float] | None = None
        self.said: p.Status | None = None
        self.clamped = False


class MoteusLink(DriveLink):
    """The loader as moteus controllers on one CAN FD bus speak it (module docstring).

    Parameters
    ----------
    bus, config, plan
        The open (FD) bus, the profile's validated moteus section, its rate plan.
    profile
        The profile (its state timeout, force limits, receive budget).
    now, wall_clock, sink
        As for :class:`~loader_rt.runtime.dbc_link.DbcLink`.
    """

    def __init__(self, bus: Bus, config: MoteusConfig, plan: RatePlan, profile: Profile, *,
                 now: Callable[[], float], wall_clock: Callable[[], float] | None = None,
                 sink: FrameSink | None = None) -> None:
        super().__init__(bus, profile, now=now, wall_clock=wall_clock, sink=sink)
        self.config, self.plan = config, plan
        self._out.fd = True
        self._ctrl: dict[Axis, _Controller] = {}
        for a in profile.axes:
            mo = config.axes[a.axis]
            torque = min(mo.max_torque_nm,
                         a.force_limit_n * mo.scale.metres_per_turn / (2 * math.pi))
            self._ctrl[a.axis] = _Controller(mo, self._axes[a.axis], config.source_id, torque,
                                             mo.watchdog_timeout_s)
        self._by_reply = {c.reply_id: c for c in self._ctrl.values()}
        self._by_cmd = {c.cmd_id & ~p.REPLY_REQUESTED: c for c in self._ctrl.values()}
        compact = self._compact = config.compact
        self._query_only = p.query_frame(compact=compact)
        """The query alone (nothing written): what a disengaged axis sends every frame."""
        self._stop = p.stop_frame(compact=compact)

    def scales_sent(self, axis: Axis) -> Scales:
        """The scales of the last position command (for tests and views)."""
        return self._ctrl[axis].scales

    def _note(self, c: _Controller, text: str) -> None:
        self._notes.append(LinkNote(LoopEventKind.DRIVE, f"{c.mo.axis.label} (moteus "
                                                         f"{c.mo.id}): {text}"))

    # ------------------------------------------------------------------ send
    def publish(self, status: HostStatus) -> Sequence[LinkNote]:
        return [*self.take_notes(), *self.flush()]

    def announce_stopped(self, status: HostStatus) -> Sequence[LinkNote]:
        return self.flush()  # moteus has no host announcement: mode 0 says it

    def command(self, frame: int, cmd: AxisCommand) -> bool:
        c = self._ctrl[cmd.axis]
        control = cmd.control
        if control is ControlRequest.ENGAGE:
            c.engaged = True
        if control in (ControlRequest.DISENGAGE, ControlRequest.REARM):
            # mode 0: the fade-out is over, or the one command that clears a latch
            c.engaged, c.last, c.mode = False, None, None
            self._out.add(c.cmd_id, self._stop)
            return True
        if c.engaged and cmd.law is not Law.NONE:
            c.last = self._position(c, cmd)
        if c.engaged and c.last is not None:
            self._out.add(c.cmd_id, c.last)
        else:
            self._out.add(c.cmd_id, self._query_only)
        return True  # every law goes out whole, in this frame

    def _position(self, c: _Controller, cmd: AxisCommand) -> bytes:
        mo = c.mo
        sc = mo.scale
        legacy = cmd.mode is CommandMode.LEGACY
        if legacy:
            new, f_ff, centre = ZERO_SCALES, cmd.f_n, 0.0
        else:
            k, b = cmd.k_n_per_m, cmd.b_n_s_per_m
            try:
                new = scales(sc, mo.gains, k, b)
            except ValueError as err:  # beyond the ceiling at run time: the ceiling
                new = Scales(min(1.0, max(0.0, sc.k_rot(k) / mo.gains.kp_nm_per_rev)),
                             min(1.0, max(0.0, sc.b_rot(b) / mo.gains.kd_nm_s_per_rev)))
                self.rx_info["scale_clamped"] += 1
                if not c.clamped:
                    self._note(c, f"law clamped to the configured gains: {err}")
                c.clamped = True
            f_ff, centre = cmd.f_n + cmd.k_n_per_m * cmd.centre_m, cmd.centre_m
        c.scales, c.mode = new, cmd.mode
        return p.position_frame(p.PositionCommand(
            sc.turns(centre), 0.0, sc.torque(f_ff), new.kp_scale, new.kd_scale,
            c.max_torque_nm, c.watchdog_s), compact=self._compact)

    def _units(self) -> Iterable[Any]:
        return self._ctrl.values()

    def _frame(self, frame: Any, now: float, wall: float | None) -> None:
        if not frame.is_extended_id:
            return  # another device's (moteus ids are 29 bit)
        arb_id = frame.arbitration_id
        c = self._by_reply.get(arb_id)
        mine = self._by_cmd.get(arb_id & ~p.REPLY_REQUESTED)
        if c is None and mine is None:
            return
        stamp = frame.timestamp if wall is not None and frame.timestamp > 0.0 else now
        data = bytes(frame.data)
        if self.sink is not None:
            self.sink(arb_id, data, frame.timestamp if wall is not None else now, True,
                      fd=bool(frame.is_fd), extended=True)
        if mine is not None:  # a host command on our controller's id: a second sender
            self.rx_errors["foreign"] += 1
            mine.rec.foreign = True
            mine.rec.foreign_count += 1
            return
        assert c is not None
        if not frame.is_fd or frame.is_remote_frame:
            self.rx_errors["not_fd"] += 1
            return
        try:
            got = p.status(p.parse(data))
        except ValueError:
            self.rx_errors["malformed"] += 1
            return
        if not all(map(math.isfinite, got[1:4])):  # a NaN position, velocity or torque
            self.rx_errors["malformed"] += 1
            return
        c.rec.frame_times_s.append(stamp)
        if c.reply is not None:
            c.rec.superseded_count += 1
            self.rx_info["superseded"] += 1
        c.reply = (got, stamp)
        change = _mode_change(c.said, got)
        if change:
            self._note(c, change)
        c.said = got

    def _settle(self, c: _Controller, now: float, wall: float | None) -> None:
        """This frame's state of ``c``: the newest reply, if fresh."""
        got, c.reply = c.reply, None
        if got is None:
            return
        st, stamp = got
        age = max(0.0, (wall if wall is not None else now) - stamp)
        if age > self._timeout:
            c.rec.stale_count += 1
            self.rx_errors["stale"] += 1
            return
        sc = c.mo.scale
        engaged = st.mode == p.Mode.POSITION and c.engaged and c.mode is not None
        c.rec.state = LoaderState(
            c.mo.axis, sc.metres(st.position_rev), sc.speed(st.velocity_rev_per_s),
            sc.force(st.torque_nm), engaged,
            c.mode if c.mode is not None else CommandMode.GRADIENT,
            st.mode == p.Mode.FAULT, st.mode == p.Mode.TIMEOUT)
        c.rec.state_time_s = now - age


def _mode_change(old: p.Status | None, new: p.Status) -> str | None:
    """What a reply says about the controller's latches that the last one did not."""
    before = None if old is None else old.mode
    if new.mode == before:
        return None
    if new.mode == p.Mode.FAULT:
        return f"fault (mode 1): {p.fault_name(new.fault)}"
    if new.mode == p.Mode.TIMEOUT:
        return "watchdog latched (mode 11): no command within watchdog_timeout"
    if before in (p.Mode.FAULT, p.Mode.TIMEOUT):
        return f"latch cleared (mode {new.mode})"
    return None


__all__ = ["RX_ERROR_KINDS", "MoteusLink"]
