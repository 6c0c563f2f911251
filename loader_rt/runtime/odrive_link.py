"""ODrive CANSimple behind the wire seam (:class:`loader_rt.runtime.link.LoaderLink`).

One drive per axis (``[odrive.axes.*]``, :mod:`loader_rt.odrive.config`). The feel
computer is unchanged: the link maps its commands onto the drive's position loop
(:mod:`loader_rt.odrive.law`) and synthesises a
:class:`~loader_rt.messages.LoaderState` per axis from what the drive says.

**Start-up**, per drive, driven by the frames (it runs on a simulated clock too):
once the drive has been heard (any frame from its node id: a drive
powered after the daemon is waited for, not judged absent), ``Get_Version`` by RTR
(0.6 answers; :data:`ANSWER_TRIES` requests unanswered for :data:`ANSWER_TIMEOUT_S`
each is 0.5): the layout follows the answer, and a drive that is not the declared
firmware is refused. Then, where the profile names the endpoints (0.6), the watchdog is read back
over SDO (``RxSdo``/``TxSdo``, each read asked up to :data:`ANSWER_TRIES` times): off, or longer than ``loader.watchdog_timeout_s``, the
drive is refused (a fault, named; it never engages). Then Set_Controller_Mode
(POSITION_CONTROL, PASSTHROUGH), Set_Limits (``vel_limit``, current), the gains of a
passive law. Only then do states reach the loop, so the supervision's ENGAGE finds a
configured drive: Set_Axis_State(CLOSED_LOOP_CONTROL) after this frame's law.

**Every frame**: Set_Input_Pos (``input_pos = d x0 / s + zero``, ``vel_ff = 0``,
``torque_ff = -d F_ff s / 2 pi``), which also feeds the drive's watchdog; the gains
only when K or b change, in the order of :func:`loader_rt.odrive.law.update_order`;
``vel_limit`` raised (Set_Limits) before a law that needs more. Legacy force commands
are the same position mode with ``pos_gain = 0`` and the force in ``torque_ff`` (the
drive's own damping, ``drive_damping``, stays in ``vel_gain``): no controller-mode
switch, so a mode switch is bumpless.

**The drive's word**: engaged = Heartbeat ``Axis_State`` 8 with the commanded mode's
gains sent; ``Axis_Error`` bits are a fault (the watchdog-expired bit the watchdog
latch), named in a :class:`~loader_rt.runtime.link.LinkNote`; position and velocity
from Get_Encoder_Estimates (its configured rate, or an RTR per frame), the force from
Get_Torques where it is read back (less the drive's own damping), else the law the
drive renders (computed, not measured). ODrive has no E2E: ``integrity_ok`` stays
True, freshness rests on the bus stamps (a state older than ``state_timeout_s``, or
a heartbeat older than that, gives no state), and a frame on one of our own command
ids is a second sender.

**Control**: ENGAGE -> CLOSED_LOOP_CONTROL; DISENGAGE -> IDLE (after the fade-out
through the gains); REARM -> Clear_Errors (the supervision engages again once the
drive reports clear); a refused drive is checked again on REARM. Nothing re-arms by
itself at start-up: a drive found in error is a latched loader to the supervision.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

from loader_rt.bus import Bus
from loader_rt.config import Profile
from loader_rt.feel.supervision import Law
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState
from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import OdriveAxis, OdriveConfig
from loader_rt.odrive.law import (
    ZERO_GAINS,
    Gains,
    cascaded_torque,
    gains,
    required_vel_limit,
    update_order,
)
from loader_rt.rates import RatePlan
from loader_rt.runtime.drive_link import DriveLink
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.link import AxisCommand, AxisReception, HostStatus, LinkNote
from loader_rt.runtime.wire import FrameSink

ANSWER_TIMEOUT_S = 0.2
"""A Get_Version or SDO request unanswered this long is asked again."""

ANSWER_TRIES = 3
"""Requests unanswered (each for :data:`ANSWER_TIMEOUT_S`) before the drive is taken not
to answer them: one lost or late answer on a loaded bus does not decide the firmware."""

RX_ERROR_KINDS = ("foreign", "stale", "flood_deferred", "error_frame", "malformed",
                  "heartbeat_lost", "recv_failed")
"""Keys of :attr:`OdriveLink.rx_errors`."""

_HOST_CMDS = frozenset({p.Cmd.SET_AXIS_STATE, p.Cmd.SET_CONTROLLER_MODE, p.Cmd.SET_INPUT_POS,
                        p.Cmd.SET_INPUT_VEL, p.Cmd.SET_INPUT_TORQUE, p.Cmd.SET_LIMITS,
                        p.Cmd.SET_POS_GAIN, p.Cmd.SET_VEL_GAINS, p.Cmd.CLEAR_ERRORS,
                        p.Cmd.ESTOP})
"""Commands only a host sends: one of them for our node from elsewhere is a second sender
(0.6's RxSdo too)."""


class _Stage:
    IDENTIFY = "identify"
    WATCHDOG = "watchdog"
    READY = "ready"
    REFUSED = "refused"


class _Setpoint(NamedTuple):
    input_pos_turns: float
    torque_ff_nm: float


class _Drive:
    """One axis's drive: its start-up, what was sent, what it said."""

    def __init__(self, od: OdriveAxis, rec: AxisReception) -> None:
        self.od, self.rec = od, rec
        self.fw = od.firmware
        self.stage = _Stage.IDENTIFY
        self.heard = False
        """A frame from this node id has arrived: start-up asks only a drive that is there."""
        self.asked_s: float | None = None
        self.asks = 0
        self.sdo_step = 0
        self.refusal = ""
        self.heartbeat: p.Heartbeat | None = None
        self.heartbeat_s = 0.0
        self.estimates: tuple[p.EncoderEstimates, float] | None = None
        self.torque_nm: float | None = None
        self.gains: Gains | None = None
        self.mode: CommandMode | None = None
        """The mode whose gains the drive holds (it does not report them)."""
        self.law: Law | None = None
        self.setpoint = _Setpoint(od.scale.zero_turns, 0.0)
        self.vel_limit = od.vel_limit_turns_per_s
        self.engage_pending = False
        self.frames_since = 0
        self.errors = 0
        self.sends = self.skipped = 0


class OdriveLink(DriveLink):
    """The loader as ODrives on one python-can bus speak CANSimple (module docstring).

    Parameters
    ----------
    bus, config, plan
        The open bus, the profile's validated ODrive section, its rate plan.
    profile
        The profile (its state timeout, watchdog bound, receive budget).
    now, wall_clock, sink
        As for :class:`~loader_rt.runtime.dbc_link.DbcLink`.
    """

    def __init__(self, bus: Bus, config: OdriveConfig, plan: RatePlan, profile: Profile, *,
                 now: Callable[[], float], wall_clock: Callable[[], float] | None = None,
                 sink: FrameSink | None = None) -> None:
        super().__init__(bus, profile, now=now, wall_clock=wall_clock, sink=sink)
        self.config, self.plan = config, plan
        self._watchdog_bound = profile.loader.watchdog_timeout_s
        self._b_min = config.b_min_n_s_per_m
        self._v_max = config.v_max_m_per_s
        self._margin = config.vel_limit_margin
        self._span = {a.axis: 2 * a.travel_m for a in profile.axes}
        self._drives = {ax: _Drive(config.axes[ax], rec) for ax, rec in self._axes.items()}
        self._by_node = {d.od.node_id: d for d in self._drives.values()}

    def drive_stage(self, axis: Axis) -> str:
        """``identify``, ``watchdog``, ``ready`` or ``refused`` (for tests and views)."""
        return self._drives[axis].stage

    def firmware(self, axis: Axis) -> p.Firmware:
        """The firmware layout in use on ``axis`` (the declared one until identified)."""
        return self._drives[axis].fw

    def gain_counts(self, axis: Axis) -> tuple[int, int]:
        """Gain updates sent and held back (inside ``gradient_min_period_s``)."""
        d = self._drives[axis]
        return d.sends, d.skipped

    # ------------------------------------------------------------------ send
    def _queue(self, d: _Drive, msg: Any) -> None:
        self._out.add(*p.encode(d.fw, d.od.node_id, msg))

    def _rtr(self, d: _Drive, cmd: p.Cmd, fw: p.Firmware | None = None) -> None:
        lay = p.layout(fw or d.fw, cmd)
        assert lay is not None
        self._out.add(p.arbitration_id(d.od.node_id, cmd), b"", lay.length)

    def _note(self, d: _Drive, text: str) -> None:
        self._notes.append(LinkNote(LoopEventKind.DRIVE, f"{d.od.axis.label} (node "
                                                         f"{d.od.node_id}): {text}"))

    def publish(self, status: HostStatus) -> Sequence[LinkNote]:
        now = self._now()
        for d in self._drives.values():
            self._start_up(d, now)
            if d.od.rtr and d.stage in (_Stage.READY, _Stage.REFUSED):
                self._rtr(d, p.Cmd.GET_ENCODER_ESTIMATES)
        return [*self.take_notes(), *self.flush()]

    def announce_stopped(self, status: HostStatus) -> Sequence[LinkNote]:
        return self.flush()  # CANSimple has no host announcement: IDLE says it

    def _start_up(self, d: _Drive, now: float) -> None:
        """One step of a drive's start-up (identify, watchdog read-back, configure)."""
        if d.stage not in (_Stage.IDENTIFY, _Stage.WATCHDOG) or not d.heard:
            return
        if d.asked_s is not None and now - d.asked_s < ANSWER_TIMEOUT_S:
            return
        if d.asks >= ANSWER_TRIES:
            if d.stage == _Stage.IDENTIFY:
                self._identified(d, None, now)
            else:
                self._note(d, "watchdog not read back (no SDO answer): the declared "
                              f"{d.od.watchdog_timeout_s:g} s is trusted")
                self._configure(d)
            return
        d.asked_s, d.asks = now, d.asks + 1
        if d.stage == _Stage.IDENTIFY:
            self._rtr(d, p.Cmd.GET_VERSION, p.Firmware.V0_6)
        else:
            ids = d.od.watchdog_sdo_ids
            assert ids is not None
            self._queue(d, p.RxSdo(p.SdoOpcode.READ, ids[d.sdo_step], 0))

    def _identified(self, d: _Drive, version: p.Version | None, now: float) -> None:
        found = p.Firmware.V0_6 if version is not None else p.Firmware.V0_5
        if version is not None:
            self._note(d, f"firmware {version.fw_major}.{version.fw_minor}."
                          f"{version.fw_revision} (CANSimple 0.6 layout)")
        if found is not d.od.firmware:
            self._refuse(d, f"the profile declares firmware {d.od.firmware.value}, the drive "
                            + ("answers Get_Version (0.6)" if version is not None
                               else "does not answer Get_Version (0.5, or not there)"))
            return
        d.fw = found
        if found is p.Firmware.V0_6 and d.od.watchdog_sdo_ids is not None:
            d.stage, d.sdo_step = _Stage.WATCHDOG, 0
            self._ask_again(d)
            self._start_up(d, now)
            return
        if found is p.Firmware.V0_6:
            self._note(d, "watchdog not read back (no watchdog_sdo_ids): the declared "
                          f"{d.od.watchdog_timeout_s:g} s is trusted")
        self._configure(d)

    def _sdo(self, d: _Drive, reply: p.TxSdo, now: float) -> None:
        ids = d.od.watchdog_sdo_ids
        if d.stage != _Stage.WATCHDOG or ids is None or reply.endpoint_id != ids[d.sdo_step]:
            return
        if d.sdo_step == 0:
            if not reply.value & 0xFF:
                self._refuse(d, "the drive's watchdog is off (enable_watchdog = False): set it "
                                "over USB before engaging (README, bring-up)")
                return
            d.sdo_step = 1
            self._ask_again(d)
            self._start_up(d, now)
            return
        timeout = p.sdo_float(reply.value)
        if not 0 < timeout <= self._watchdog_bound + 1e-9:
            self._refuse(d, f"the drive's watchdog_timeout {timeout:g} s is not within the "
                            f"profile's bound loader.watchdog_timeout_s {self._watchdog_bound:g} s")
            return
        self._note(d, f"watchdog on, {timeout:g} s (read back over SDO)")
        self._configure(d)

    @staticmethod
    def _ask_again(d: _Drive) -> None:
        """The next start-up request is a new question: asked now, tries counted afresh."""
        d.asked_s, d.asks = None, 0

    def _refuse(self, d: _Drive, why: str) -> None:
        d.stage, d.refusal = _Stage.REFUSED, why
        self._note(d, f"refused to engage: {why}")

    def _configure(self, d: _Drive) -> None:
        """Position mode, limits and a passive law (the drive's own damping only)."""
        od = d.od
        self._queue(d, p.SetControllerMode(p.ControlMode.POSITION_CONTROL, p.InputMode.PASSTHROUGH))
        self._queue(d, p.SetLimits(d.vel_limit, od.current_limit_a))
        self._send_gains(d, gains(od.scale, 0.0, od.hardware_damping_n_s_per_m), first=True)
        d.stage, d.asked_s = _Stage.READY, None

    def _send_gains(self, d: _Drive, new: Gains, *, first: bool = False) -> None:
        old = ZERO_GAINS if d.gains is None else d.gains
        step = update_order(old, new)
        pos = p.SetPosGain(new.pos_gain_per_s)
        vel = p.SetVelGains(new.vel_gain_nm_s_per_turn, 0.0)
        for msg, due in ((pos, step.send_pos or first), (vel, step.send_vel or first)) \
                if step.pos_first or first else ((vel, step.send_vel), (pos, step.send_pos)):
            if due:
                self._queue(d, msg)
        d.gains = new
        d.sends += 1

    def command(self, frame: int, cmd: AxisCommand) -> bool:
        d = self._drives[cmd.axis]
        kept = True
        if d.stage == _Stage.READY:
            if cmd.law is not Law.NONE:
                kept = self._law(d, cmd)
            # the setpoint every frame (the drive's watchdog feed): this law's, or the last
            sp = d.setpoint
            self._queue(d, p.SetInputPos(sp.input_pos_turns, 0.0, sp.torque_ff_nm))
        self._control(d, cmd.control)
        return kept

    def _law(self, d: _Drive, cmd: AxisCommand) -> bool:
        """The gains and the setpoint of this frame's law; False if the gains were held."""
        od = d.od
        legacy = cmd.mode is CommandMode.LEGACY
        k = 0.0 if legacy else cmd.k_n_per_m
        b = (0.0 if legacy else cmd.b_n_s_per_m) + od.hardware_damping_n_s_per_m
        if k > 0.0 and b < self._b_min:
            b = self._b_min  # K > 0 needs b > 0 in a cascaded loop (refused at start-up)
            self.rx_info["b_floored"] += 1
        new = gains(od.scale, k, b)
        d.frames_since += 1
        kept = True
        if new != d.gains:
            if (cmd.blend or cmd.law is not d.law or d.mode is not cmd.mode
                    or d.frames_since >= self.plan.gradient_min_frames):
                need = required_vel_limit(od.scale, k, b, span_m=self._span[od.axis],
                                          v_max_m_per_s=self._v_max, margin=self._margin)
                if need > d.vel_limit:
                    if need > od.vel_limit_max_turns_per_s and d.vel_limit < od.vel_limit_max_turns_per_s:
                        self._note(d, f"vel_limit {need:.3g} turn/s needed, "
                                      f"{od.vel_limit_max_turns_per_s:g} allowed: the spring is "
                                      "clipped far from the centre")
                    d.vel_limit = min(need, od.vel_limit_max_turns_per_s)
                    self._queue(d, p.SetLimits(d.vel_limit, od.current_limit_a))
                self._send_gains(d, new)
                d.frames_since = 0
            else:
                d.skipped += 1
                return False  # the drive renders the last law: keep its setpoint too
        d.law, d.mode = cmd.law, cmd.mode
        f_ff = cmd.f_n if legacy else cmd.f_n + cmd.k_n_per_m * cmd.centre_m
        centre = od.scale.turns(0.0 if legacy else cmd.centre_m)
        d.setpoint = _Setpoint(centre, od.scale.torque(f_ff))
        return kept

    def _control(self, d: _Drive, control: ControlRequest | None) -> None:
        if control is ControlRequest.ENGAGE:
            d.engage_pending = True
        elif control is ControlRequest.DISENGAGE:
            d.engage_pending = False
            self._queue(d, p.SetAxisState(p.AxisState.IDLE))
        elif control is ControlRequest.REARM:
            self._queue(d, p.ClearErrors(0))
            if d.stage == _Stage.REFUSED:  # checked again, never engaged unchecked
                d.stage, d.refusal = _Stage.IDENTIFY, ""
                d.heard = False  # (a drive power-cycled meanwhile is waited for again)
                self._ask_again(d)
        if d.engage_pending and d.stage == _Stage.READY:
            d.engage_pending = False
            self._queue(d, p.SetAxisState(p.AxisState.CLOSED_LOOP_CONTROL))

    def _units(self) -> Iterable[Any]:
        return self._drives.values()

    def _frame(self, frame: Any, now: float, wall: float | None) -> None:
        if frame.is_extended_id:
            return
        node, cmd = p.split_id(frame.arbitration_id)
        d = self._by_node.get(node)
        if d is None:
            return  # another device on the bus
        stamp = frame.timestamp if wall is not None and frame.timestamp > 0.0 else now
        data = bytes(frame.data)
        if self.sink is not None:
            t_log = frame.timestamp if wall is not None else now
            if frame.is_remote_frame:
                self.sink(frame.arbitration_id, data, t_log, True, remote_dlc=frame.dlc)
            else:  # (a plain four-argument sink sees every data frame)
                self.sink(frame.arbitration_id, data, t_log, True)
        if cmd in _HOST_CMDS or (cmd == p.Cmd.RX_SDO and d.fw is p.Firmware.V0_6):
            if not frame.is_remote_frame:
                self.rx_errors["foreign"] += 1
                d.rec.foreign = True
                d.rec.foreign_count += 1
            return
        if frame.is_remote_frame:
            return  # another host's request: the drive's answer is read like ours
        d.heard = True  # a frame of the drive's own (not one of ours, nor an RTR)
        fw = p.Firmware.V0_6 if cmd == p.Cmd.GET_VERSION else d.fw
        try:
            msg = p.decode(fw, cmd, data)
        except ValueError:
            self.rx_errors["malformed"] += 1
            return
        self._drive_said(d, msg, stamp, now)

    def _drive_said(self, d: _Drive, msg: Any, stamp: float, now: float) -> None:
        """Keep what one decoded drive frame says."""
        if isinstance(msg, p.EncoderEstimates):
            d.rec.frame_times_s.append(stamp)
            if d.estimates is not None and d.rec.frame_times_s[:-1]:
                d.rec.superseded_count += 1
                self.rx_info["superseded"] += 1
            d.estimates = (msg, stamp)
        elif isinstance(msg, p.Heartbeat):
            change = _error_change(d, msg)
            if change:
                self._note(d, change)
            d.heartbeat, d.heartbeat_s = msg, stamp
        elif isinstance(msg, p.Torques):
            d.torque_nm = msg.torque_estimate_nm
        elif isinstance(msg, p.Version):
            if d.stage == _Stage.IDENTIFY and d.asked_s is not None:
                self._identified(d, msg, now)
        elif isinstance(msg, p.TxSdo):
            self._sdo(d, msg, now)

    def _settle(self, d: _Drive, now: float, wall: float | None) -> None:
        """This frame's state of ``d``: from the newest estimates, if fresh, while the
        drive's heartbeat is fresh; none before the drive is configured (or refused)."""
        rec, est = d.rec, d.estimates
        d.estimates = None
        if est is None or d.stage not in (_Stage.READY, _Stage.REFUSED):
            return
        msg, stamp = est
        ref = wall if wall is not None else now
        age = max(0.0, ref - stamp)
        if age > self._timeout:
            rec.stale_count += 1
            self.rx_errors["stale"] += 1
            return
        hb = d.heartbeat
        if hb is None or ref - d.heartbeat_s > self._timeout:
            self.rx_errors["heartbeat_lost"] += 1  # no word on the drive's state: no state
            return
        rec.state, rec.state_time_s = _drive_state(d, hb, msg), now - age

def _error_change(d: _Drive, hb: p.Heartbeat) -> str | None:
    """What a heartbeat says about the drive's errors that the last one did not."""
    old = d.heartbeat
    if hb.axis_error and (old is None or old.axis_error != hb.axis_error):
        return (f"drive error {p.error_names(d.fw, hb.axis_error)} "
                f"(state {_state_name(hb.axis_state)})")
    if old is not None and old.axis_error and not hb.axis_error:
        return "drive errors cleared"
    return None


def _drive_state(d: _Drive, hb: p.Heartbeat, est: p.EncoderEstimates) -> LoaderState:
    """The drive's word as the loop reads a loader's: position, velocity, force (read back,
    or the law it renders), engaged in the commanded mode, its error and watchdog bits."""
    od = d.od
    sc = od.scale
    x, v = sc.metres(est.pos_turns), sc.speed(est.vel_turns_per_s)
    if od.torque_readback and d.torque_nm is not None:
        torque = d.torque_nm
    else:  # no read-back: the law the drive renders (computed, not measured)
        sp = d.setpoint
        torque = cascaded_torque(d.gains or ZERO_GAINS, input_pos_turns=sp.input_pos_turns,
                                 vel_ff_turns_per_s=0.0, torque_ff_nm=sp.torque_ff_nm,
                                 pos_turns=est.pos_turns, vel_turns_per_s=est.vel_turns_per_s,
                                 vel_limit_turns_per_s=d.vel_limit,
                                 torque_limit_nm=od.torque_limit_nm)
    # the loader's own damping is not part of the law the loop commands
    force = sc.force(torque) - od.hardware_damping_n_s_per_m * v
    watchdog = bool(hb.axis_error & p.WATCHDOG_EXPIRED[d.fw])
    fault = bool(hb.axis_error & ~p.WATCHDOG_EXPIRED[d.fw]) or d.stage == _Stage.REFUSED
    engaged = hb.axis_state == p.AxisState.CLOSED_LOOP_CONTROL and d.mode is not None
    return LoaderState(od.axis, x, v, force, engaged,
                       d.mode if d.mode is not None else CommandMode.GRADIENT,
                       fault, watchdog)


def _state_name(state: int) -> str:
    try:
        return p.AxisState(state).name
    except ValueError:
        return str(state)


__all__ = ["ANSWER_TIMEOUT_S", "ANSWER_TRIES", "RX_ERROR_KINDS", "OdriveLink"]
