"""The drive fault campaigns across processes, over python-can-remote (issues 20, 23, 24).

    .venv/bin/python tools/drive_campaign.py [--drive odrive|moteus|cia402|all]
                                             [--only NAME]... [--json]

The ODrive's rows are below; the moteus and CiA 402 rows (``--drive moteus``, ``--drive
cia402``: a fault raised in the drive, a stream lost, a second sender, a profile the
drive cannot render) are judged from the drive's own word on the bus and the daemon's
summary (see the section of this file that defines them).

Each row on a fresh bus: a python-can-remote server on 127.0.0.1, the emulated drive
as its own process (``loader-rt plant --protocol odrive --profile dms-pitch-odrive``,
with ``--drive-fault`` where the row injects in the drive), the feel computer as its
own process (``loader-rt run --profile dms-pitch-odrive --json``, real clock), and in
this process a recorder (:class:`~loader_rt.testing.recorder.BusRecorder`, frames
decoded with :mod:`loader_rt.odrive.protocol`) and, for one row, a third node.

What is judged is what the bus and the daemon's JSON summary show:

- ``daemon killed``: after a SIGKILL of ``loader-rt run`` the drive's Heartbeat shows
  IDLE with WATCHDOG_TIMER_EXPIRED within the watchdog timeout, counted in the drive's
  own heartbeats (every ``heartbeat_msg_rate_ms`` of drive time) after the last
  setpoint on the bus; a new daemon identifies the drive but sends neither
  Clear_Errors nor CLOSED_LOOP_CONTROL, and exits 5 (latched);
- ``heartbeat lost``, ``estimates lost``: the drive stops that stream; the daemon's
  switch to the safe law (its first gains frame after the loss: the gains go out only
  when K or b change) comes within 3 of its frames (Set_Input_Pos, one a frame) after
  the last frame of the stream, plus one frame of transport (the relay delivers a frame
  the recorder saw near the end of a daemon frame only after that frame read its bus);
- ``drive error``: DRV_FAULT raised in the drive: its Heartbeat says so, IDLE; the
  daemon names it, holds the axis LATCHED (``rearm_latched = false``) and sends no
  Clear_Errors until the operator's SIGUSR1, then Clear_Errors and CLOSED_LOOP_CONTROL,
  and the drive is armed again;
- ``second sender``: a third node sends one Set_Input_Pos to our node: the daemon
  reports a second sender and switches to the safe law within 1 frame (+ transport);
- ``b below b_min``, ``force beyond the torque range``: a profile the drive cannot
  render is refused with one line (exit 2) and the daemon puts no frame on the bus.

Exit status: 0 if every row passed, 1 if one failed, 2 if the campaign could not run.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

from loader_rt.bus import Frame, make_frame, open_bus
from loader_rt.cia402.objects import State, state_of
from loader_rt.config import BusConfig, load_profile
from loader_rt.moteus import protocol as mo
from loader_rt.odrive import protocol as p
from loader_rt.testing.processes import ServerError, remote_server, stop_process
from loader_rt.testing.recorder import BusRecorder

PROFILE_NAME = "dms-pitch-odrive"
PROFILE = load_profile(PROFILE_NAME)
FW = p.Firmware.V0_6
NODE = 0
WATCHDOG = p.WATCHDOG_EXPIRED[FW]
HEARTBEAT_S = 0.010  # heartbeat_msg_rate_ms of the profile
FAULT_AT_S = 8.0  # drive time of an injected fault: the daemon is engaged well before
TRANSPORT_FRAMES = 1
RUN = [sys.executable, "-m", "loader_rt"]


class CampaignError(Exception):
    """The campaign could not run (not a row's verdict)."""


class Seen(NamedTuple):
    """One CANSimple frame as the recorder decoded it."""

    node: int
    cmd: int
    msg: Any  # the protocol's named tuple; None for an RTR or a frame it cannot read


def _decode(frame: Frame) -> Seen | None:
    if frame.is_error_frame or frame.is_extended_id:
        return None
    node, cmd = p.split_id(frame.arbitration_id)
    if frame.is_remote_frame:
        return Seen(node, cmd, None)
    try:
        return Seen(node, cmd, p.decode(FW, cmd, bytes(frame.data)))
    except ValueError:
        return Seen(node, cmd, None)


@dataclass
class Rig:
    """One row's processes and recorder (the drive's protocol and built-in profile)."""

    url: str
    recorder: BusRecorder[Any]
    procs: dict[str, subprocess.Popen[str]]
    protocol: str = "odrive"
    profile: str = PROFILE_NAME
    fd: bool = False
    plant_args: tuple[str, ...] = ()

    def seen(self, start: int = 0) -> list[Any]:
        return [r.decoded for r in self.recorder.since(start) if r.decoded is not None]

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[str]:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        self.procs[name] = proc
        return proc

    def plant(self, *extra: str) -> None:
        self.start("plant", [*RUN, "plant", "--protocol", self.protocol, "-i", "remote", "-c",
                             self.url, "--profile", self.profile, *self.plant_args,
                             *extra])

    def daemon(self, name: str = "daemon", source: tuple[str, ...] | None = None,
               *extra: str) -> subprocess.Popen[str]:
        source = source if source is not None else ("--profile", self.profile)
        return self.start(name, [*RUN, "run", "-i", "remote", "-c", self.url, *source,
                                 "--json", *extra])

    def wait(self, what: str, ok: Callable[[], bool], timeout_s: float = 40.0,
             alive: tuple[str, ...] = ("plant", "daemon")) -> None:
        deadline = time.monotonic() + timeout_s
        while not ok():
            for name in alive:
                proc = self.procs.get(name)
                if proc is not None and proc.poll() is not None:
                    raise CampaignError(f"{name} exited ({proc.returncode}) while waiting for "
                                        f"{what}: {proc.stderr.read() if proc.stderr else ''}")
            if time.monotonic() > deadline:
                raise CampaignError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(0.02)  # polling the recorder against a deadline

    def engaged(self) -> None:
        what, ok = ENGAGED[self.protocol]
        self.wait(what, lambda: ok(self.seen()))

    def drive_up(self) -> None:
        """Wait for the drive's first word where the daemon's start-up needs it there
        (CiA 402: its SDO start-up refuses a drive that does not answer)."""
        if self.protocol == "cia402":
            self.wait("the drive's boot-up message", lambda: (CIA_HEARTBEAT, b"\x00")
                      in self.seen(), 20.0, alive=("plant",))


def _is(s: Seen, cmd: p.Cmd) -> bool:
    return s.node == NODE and s.cmd == cmd and s.msg is not None


def _summary(proc: subprocess.Popen[str], stop: signal.Signals | None = signal.SIGTERM,
             timeout_s: float = 30.0) -> tuple[int, dict[str, Any], str]:
    if stop is not None and proc.poll() is None:
        proc.send_signal(stop)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise CampaignError("the daemon did not stop") from None
    try:
        summary = json.loads(out) if out.strip() else {}
    except json.JSONDecodeError:
        raise CampaignError(f"the daemon printed no JSON summary: {err.strip()}") from None
    return proc.returncode, summary, err


def _kinds(summary: dict[str, Any]) -> list[str]:
    return [e["kind"] for e in summary.get("events", [])]


def _frames_to_safe_law(seen: list[Seen], after: int) -> int | None:
    """Setpoint frames from index ``after`` to the first gains frame after it (the safe
    law's: gains go out only when K or b change); None if none came."""
    frames = 0
    for s in seen[after + 1:]:
        if _is(s, p.Cmd.SET_INPUT_POS):
            frames += 1
        elif _is(s, p.Cmd.SET_POS_GAIN) or _is(s, p.Cmd.SET_VEL_GAINS):
            return frames
    return None


# --------------------------------------------------------------------------- rows

Verdict = tuple[bool, str]


def row_daemon_killed(rig: Rig) -> Verdict:
    rig.plant()
    rig.daemon()
    rig.engaged()
    time.sleep(1.0)  # a second of steady frames
    rig.procs["daemon"].send_signal(signal.SIGKILL)
    rig.procs["daemon"].wait(10)
    n_kill = len(rig.recorder)
    rig.wait("the watchdog's disarm", lambda: any(
        _is(s, p.Cmd.HEARTBEAT) and s.msg.axis_error & WATCHDOG for s in rig.seen(n_kill)),
        20.0, alive=("plant",))
    seen = rig.seen()
    last_sp = max(i for i, s in enumerate(seen) if _is(s, p.Cmd.SET_INPUT_POS))
    beats = [s.msg for s in seen[last_sp:] if _is(s, p.Cmd.HEARTBEAT)]
    first = next(i for i, hb in enumerate(beats) if hb.axis_error & WATCHDOG)
    bound = round(PROFILE.loader.watchdog_timeout_s / HEARTBEAT_S) + 2
    idle = beats[first].axis_state == p.AxisState.IDLE
    n_new = len(rig.recorder)
    rc, summary, _ = _summary(rig.daemon("daemon2", ("--profile", PROFILE_NAME),
                                         "--duration", "3"), stop=None)
    new = rig.seen(n_new)
    touched = [s for s in new if _is(s, p.Cmd.CLEAR_ERRORS) or (
        _is(s, p.Cmd.SET_AXIS_STATE)
        and s.msg.requested_state == p.AxisState.CLOSED_LOOP_CONTROL)]
    started = any(s.node == NODE and s.cmd == p.Cmd.GET_VERSION for s in new)
    named = any("WATCHDOG_TIMER_EXPIRED" in e["event"] for e in summary.get("events", []))
    ok = first <= bound and idle and not touched and started and named and rc == 5
    return ok, (f"disarmed {first} heartbeats ({first * HEARTBEAT_S * 1e3:.0f} ms of drive "
                f"time) after the last setpoint (bound {bound}), "
                f"{'IDLE' if idle else 'not IDLE'}; a new daemon: "
                f"{'started up' if started else 'no Get_Version'}, "
                f"{len(touched)} Clear_Errors/CLOSED_LOOP frames, the watchdog "
                f"{'named' if named else 'not named'}, exit {rc}")


def _row_stream_lost(kind: str, stream: p.Cmd) -> Callable[[Rig], Verdict]:
    def row(rig: Rig) -> Verdict:
        rig.plant("--drive-fault", f"{kind}@{FAULT_AT_S:g}")
        rig.daemon()
        rig.engaged()
        n0 = len(rig.recorder)
        rig.wait(f"the last {stream.name} and the safe law", lambda: (
            bool(seen := rig.seen(n0)) and _last_before_gap(seen, stream) is not None
            and _frames_to_safe_law(seen, _last_before_gap(seen, stream) or 0) is not None),
            FAULT_AT_S + 20.0)
        seen = rig.seen(n0)
        last = _last_before_gap(seen, stream)
        assert last is not None
        frames = _frames_to_safe_law(seen, last)
        rc, summary, _ = _summary(rig.procs["daemon"])
        lost = "state_lost" in _kinds(summary)
        ok = frames is not None and frames <= 3 + TRANSPORT_FRAMES and lost
        return ok, (f"the safe law {frames} frames after the last {stream.name} "
                    f"(bound 3 + {TRANSPORT_FRAMES} transport); 'loader state lost' "
                    f"{'reported' if lost else 'not reported'}; exit {rc}")
    return row


def _last_before_gap(seen: list[Seen], stream: p.Cmd) -> int | None:
    """Index of the last ``stream`` frame followed by a gap of 20 setpoint frames."""
    last, since = None, 0
    for i, s in enumerate(seen):
        if _is(s, stream):
            last, since = i, 0
        elif _is(s, p.Cmd.SET_INPUT_POS):
            since += 1
            if last is not None and since >= 20:
                return last
    return None


def row_drive_error(rig: Rig) -> Verdict:
    rig.plant("--drive-fault", f"DRV_FAULT@{FAULT_AT_S:g}")
    rig.daemon()
    rig.engaged()
    n0 = len(rig.recorder)
    rig.wait("DRV_FAULT in the Heartbeat", lambda: any(
        _is(s, p.Cmd.HEARTBEAT) and s.msg.axis_error & 0x20 for s in rig.seen(n0)),
        FAULT_AT_S + 20.0)
    n_fault = len(rig.recorder)
    hold = PROFILE.supervision.recover_hold_s
    time.sleep(hold * 3 + 1.0)  # the policy's first attempt would have come by now
    held = rig.seen(n_fault)
    cleared_early = any(_is(s, p.Cmd.CLEAR_ERRORS) for s in held)
    idle = all(s.msg.axis_state == p.AxisState.IDLE for s in held if _is(s, p.Cmd.HEARTBEAT))
    n_rearm = len(rig.recorder)
    rig.procs["daemon"].send_signal(signal.SIGUSR1)  # the operator's re-arm
    rig.wait("the drive armed again", lambda: any(
        _is(s, p.Cmd.HEARTBEAT) and s.msg.axis_state == p.AxisState.CLOSED_LOOP_CONTROL
        and not s.msg.axis_error for s in rig.seen(n_rearm)), 20.0)
    after = rig.seen(n_rearm)
    order = [s.cmd for s in after if _is(s, p.Cmd.CLEAR_ERRORS) or (
        _is(s, p.Cmd.SET_AXIS_STATE) and s.msg.requested_state == 8)]
    rearmed = order[:2] == [p.Cmd.CLEAR_ERRORS, p.Cmd.SET_AXIS_STATE]
    rc, summary, _ = _summary(rig.procs["daemon"])
    kinds = _kinds(summary)
    named = any("DRV_FAULT" in e["event"] for e in summary.get("events", []))
    ok = (not cleared_early and idle and rearmed and named and "rearm_held" in kinds
          and "operator_rearm" in kinds)
    return ok, (f"IDLE with DRV_FAULT, {'named' if named else 'not named'} by the daemon; "
                f"{'Clear_Errors before the operator' if cleared_early else 'no Clear_Errors'}"
                f" for {hold * 3 + 1:g} s ({'rearm_held' if 'rearm_held' in kinds else 'no'} "
                f"event); SIGUSR1 -> {'Clear_Errors, CLOSED_LOOP_CONTROL' if rearmed else order}"
                f", armed again; exit {rc}")


def row_second_sender(rig: Rig) -> Verdict:
    rig.plant()
    rig.daemon()
    rig.engaged()
    time.sleep(0.5)
    n0 = len(rig.recorder)
    third = open_bus(BusConfig(interface="remote", channel=rig.url))
    try:
        arb_id, data = p.encode(FW, NODE, p.SetInputPos(2.0, 0.0, 0.0))
        third.send(make_frame(arb_id, data))
        time.sleep(1.0)
    finally:
        third.shutdown()
    seen = rig.seen(n0)
    # the forged frame: the first Set_Input_Pos with its 2 turns
    forged = next((i for i, s in enumerate(seen) if _is(s, p.Cmd.SET_INPUT_POS)
                   and s.msg.input_pos_turns == 2.0), None)
    frames = None if forged is None else _frames_to_safe_law(seen, forged)
    rc, summary, _ = _summary(rig.procs["daemon"])
    detected = "foreign_sender" in _kinds(summary)
    ok = detected and frames is not None and frames <= 1 + TRANSPORT_FRAMES
    return ok, (f"second sender {'reported' if detected else 'not reported'}; the safe law "
                f"{frames} frames after the forged setpoint (bound 1 + {TRANSPORT_FRAMES}); "
                f"exit {rc}")


def _row_refused(change: Callable[[str], str], needle: str) -> Callable[[Rig], Verdict]:
    def row(rig: Rig) -> Verdict:
        text = resources.files("loader_rt.profiles").joinpath(f"{rig.profile}.toml").read_text()
        with tempfile.TemporaryDirectory(prefix="drive-campaign-") as tmp:
            path = Path(tmp) / "bad.toml"
            changed = change(text)
            if changed == text:
                raise CampaignError(f"the row's change does not apply to {rig.profile}.toml")
            path.write_text(changed)
            n0 = len(rig.recorder)
            rc, _, err = _summary(rig.daemon("daemon", ("--config", str(path))), stop=None)
        time.sleep(0.3)
        sent = len(rig.seen(n0))
        lines = err.strip().splitlines()
        ok = rc == 2 and len(lines) == 1 and needle in lines[0] and sent == 0
        return ok, f"exit {rc}, {len(lines)} line(s): {lines[0] if lines else ''!r}; " \
                   f"{sent} frames on the bus"
    return row


ROWS: dict[str, Callable[[Rig], Verdict]] = {
    "daemon killed": row_daemon_killed,
    "heartbeat lost": _row_stream_lost("heartbeat-lost", p.Cmd.HEARTBEAT),
    "estimates lost": _row_stream_lost("estimates-lost", p.Cmd.GET_ENCODER_ESTIMATES),
    "drive error": row_drive_error,
    "second sender": row_second_sender,
    "b below b_min": _row_refused(
        lambda t: t.replace("b_min_n_s_per_m = 1.0", "b_min_n_s_per_m = 500.0"), "b_min"),
    "force beyond the torque range": _row_refused(
        lambda t: t.replace("current_limit_a = 60.0", "current_limit_a = 5.0"), "torque"),
}


# --------------------------------------------------------------------------- moteus, CiA 402
#
# The same processes; judged from the bus (the drive's own word: a moteus reply's mode
# and fault, a CiA 402 EMCY and statusword) and the daemon's JSON summary (what it named,
# what it did). The frame bounds of these reactions are measured on the simulated clock
# (tests/test_drive_faults.py, tests/test_moteus_closed_loop.py,
# tests/test_cia402_closed_loop.py); here: that they happen across processes.


class MoteusSaid(NamedTuple):
    """One moteus frame: a reply (to the host) or a command, its registers."""

    reply: bool
    status: mo.Status | None  # a reply's query values; None for a command


def _moteus(frame: Frame) -> MoteusSaid | None:
    if frame.is_error_frame or not frame.is_extended_id:
        return None
    reply = not frame.arbitration_id & mo.REPLY_REQUESTED
    try:
        parsed = mo.parse(bytes(frame.data))
        return MoteusSaid(reply, mo.status(parsed) if reply else None)
    except ValueError:
        return MoteusSaid(reply, None)


def _cob(frame: Frame) -> tuple[int, bytes] | None:
    if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
        return None
    return frame.arbitration_id, bytes(frame.data)


CIA_NODE = 1
CIA_TPDO1, CIA_EMCY, CIA_RPDO1 = 0x180 + CIA_NODE, 0x080 + CIA_NODE, 0x200 + CIA_NODE
CIA_HEARTBEAT = 0x700 + CIA_NODE


def _moteus_modes(seen: list[MoteusSaid]) -> list[tuple[int, int]]:
    return [(s.status.mode, s.status.fault) for s in seen if s.reply and s.status is not None]


def _cia_states(seen: list[tuple[int, bytes]]) -> list[State | None]:
    return [state_of(int.from_bytes(d[:2], "little")) for i, d in seen if i == CIA_TPDO1]


def _emcy_codes(seen: list[tuple[int, bytes]]) -> list[int]:
    return [int.from_bytes(d[:2], "little") for i, d in seen if i == CIA_EMCY and len(d) >= 2]


ENGAGED: dict[str, tuple[str, Callable[[list[Any]], bool]]] = {
    "odrive": ("the drive in CLOSED_LOOP_CONTROL", lambda seen: any(
        _is(s, p.Cmd.HEARTBEAT) and s.msg.axis_state == p.AxisState.CLOSED_LOOP_CONTROL
        for s in seen)),
    "moteus": ("the controller in position mode (mode 10)",
               lambda seen: any(m == mo.Mode.POSITION for m, _ in _moteus_modes(seen))),
    "cia402": ("the drive in OPERATION ENABLED",
               lambda seen: State.OPERATION_ENABLED in _cia_states(seen)),
}
"""Per drive: what engaged is, and how the bus shows it."""


def _row_error(kind: str, named: str, shown: Callable[[list[Any]], bool]) -> Callable[[Rig], Verdict]:
    """The drive raises ``kind`` (``--drive-fault``): the bus shows it (``shown``), the
    daemon names it (``named`` in an event), holds the axis for the operator
    (``rearm_held``: ``rearm_latched = false``) and re-arms nothing by itself."""
    def row(rig: Rig) -> Verdict:
        rig.plant("--drive-fault", f"{kind}@{FAULT_AT_S:g}")
        rig.drive_up()
        rig.daemon()
        rig.engaged()
        n0 = len(rig.recorder)
        rig.wait(f"the drive's word of {kind}", lambda: shown(rig.seen(n0)), FAULT_AT_S + 20.0)
        hold = load_profile(rig.profile).supervision.recover_hold_s
        time.sleep(hold * 3 + 1.0)  # the policy's first attempt would have come by now
        still = ENGAGED[rig.protocol][1](rig.seen(len(rig.recorder) - 50))
        rc, summary, _ = _summary(rig.procs["daemon"])
        kinds = _kinds(summary)
        said = any(named in e["event"] for e in summary.get("events", []))
        ok = said and "rearm_held" in kinds and not still
        return ok, (f"the drive's word shows {kind}; {'named' if said else 'not named'} by "
                    f"the daemon ({named!r}); {'rearm_held' if 'rearm_held' in kinds else 'no'}"
                    f" event; {'engaged again' if still else 'not re-armed'} "
                    f"{hold * 3 + 1:g} s later; exit {rc}")
    return row


def _row_loss(kind: str, gone: Callable[[list[Any]], bool]) -> Callable[[Rig], Verdict]:
    """The drive stops a stream (``--drive-fault``): the bus shows the stream gone
    (``gone`` on the last second of frames) and the daemon reports the state lost after
    the fault's time (a state lost before it is no verdict on this row: counted apart)."""
    def row(rig: Rig) -> Verdict:
        t0 = time.monotonic()
        rig.plant("--drive-fault", f"{kind}@{FAULT_AT_S:g}")
        rig.drive_up()
        rig.daemon()
        rig.engaged()
        t_engaged = time.monotonic()
        time.sleep(max(0.0, t0 + FAULT_AT_S + 4.0 - time.monotonic()))
        n_last = len(rig.recorder)
        time.sleep(1.0)
        stopped = gone(rig.seen(n_last))
        rc, summary, _ = _summary(rig.procs["daemon"])
        events = summary.get("events", [])
        running = next((e["t_s"] for e in events if e["kind"] == "running"), None)
        # the fault's drive time counts from the plant's first sample, after t0: in the
        # daemon's time it is no earlier than this
        fault_s = None if running is None else running + (t0 + FAULT_AT_S - t_engaged) - 0.5
        lost = [e["t_s"] for e in events if e["kind"] == "state_lost"]
        after = [t for t in lost if fault_s is not None and t >= fault_s]
        early = len(lost) - len(after)
        ok = stopped and bool(after)
        return ok, (f"the stream {'gone' if stopped else 'still'} on the bus after {kind}; "
                    f"'loader state lost' {'reported' if after else 'not reported'} after it"
                    + (f" ({early} before the fault: a late state at start-up)" if early else "")
                    + f"; exit {rc}")
    return row


def _row_second(frame: Callable[[], Frame]) -> Callable[[Rig], Verdict]:
    """A third node sends one frame on our command id: the daemon reports a second sender."""
    def row(rig: Rig) -> Verdict:
        rig.plant()
        rig.drive_up()
        rig.daemon()
        rig.engaged()
        time.sleep(0.5)
        third = open_bus(BusConfig(interface="remote", channel=rig.url, fd=rig.fd))
        forged = frame()
        n0 = len(rig.recorder)
        try:
            third.send(forged)
            # the forged frame on the bus (the recorder saw it), else the relay lost it
            rig.wait("the forged frame on the bus", lambda: any(
                r.frame.arbitration_id == forged.arbitration_id
                and bytes(r.frame.data) == bytes(forged.data)
                for r in rig.recorder.since(n0)), 5.0)
            time.sleep(1.0)
        finally:
            third.shutdown()
        rc, summary, _ = _summary(rig.procs["daemon"])
        detected = "foreign_sender" in _kinds(summary)
        return detected, (f"the forged frame on the bus; second sender "
                          f"{'reported' if detected else 'not reported'} (rejected frames "
                          f"{summary.get('rx_errors')}); exit {rc}")
    return row


def _moteus_forged() -> Frame:
    data = mo.position_frame(mo.PositionCommand(2.0, 0.0, 0.0, 1.0, 1.0, 4.0, 0.1))
    return make_frame(mo.arbitration_id(0, 1), data, fd=True, extended=True)


MOTEUS_PLANT = ("--inner-rate", "10000")
"""The emulated moteus at 10 kHz rather than its 30 kHz PWM rate: at 30 kHz a Python
controller overruns most of its 1 ms samples on a 2-core machine (4090 of 9216 in a
9-s run), its replies come late and the daemon rightly loses the state; at 10 kHz
(718 overruns) it keeps time. The law it renders is the same."""


@dataclass(frozen=True)
class DriveRows:
    """One drive's campaign: its built-in profile, recorder decoding, rows."""

    profile: str
    decode: Callable[[Frame], Any]
    rows: dict[str, Callable[[Rig], Verdict]]
    fd: bool = False
    plant_args: tuple[str, ...] = ()
    """Options of the emulated drive's process (the moteus's control rate)."""


DRIVES: dict[str, DriveRows] = {
    "odrive": DriveRows(PROFILE_NAME, _decode, ROWS),
    "moteus": DriveRows("dms-pitch-moteus", _moteus, {
        "fault": _row_error("33", "33 motor driver fault", lambda seen: any(
            m == mo.Mode.FAULT and f == 33 for m, f in _moteus_modes(seen))),
        "replies lost": _row_loss("replies-lost", lambda seen: not _moteus_modes(seen)),
        "second sender": _row_second(_moteus_forged),
        "K above the kp ceiling": _row_refused(
            lambda t: t.replace("kp_nm_per_rev = 1.0", "kp_nm_per_rev = 0.5"), "kp"),
    }, fd=True, plant_args=MOTEUS_PLANT),
    "cia402": DriveRows("dms-pitch-cia402", _cob, {
        "fault": _row_error("0x2310", "EMCY 0x2310 (continuous over-current)",
                            lambda seen: 0x2310 in _emcy_codes(seen)
                            and State.FAULT in _cia_states(seen)),
        "heartbeat lost": _row_loss("heartbeat-lost", lambda seen: not any(
            i == CIA_HEARTBEAT for i, _ in seen)),
        "TPDO lost": _row_loss("tpdo-lost", lambda seen: not _cia_states(seen)),
        "second sender": _row_second(lambda: make_frame(CIA_RPDO1, bytes([0x0F, 0, 0x10, 0x27]))),
        "gradient mode": _row_refused(
            lambda t: t.replace('mode = "legacy"', 'mode = "gradient"'), "gradient"),
    }),
}
"""Every drive's rows (``--drive``)."""


def run_row(drive: str, name: str) -> Verdict:
    d = DRIVES[drive]
    with remote_server("drive-campaign") as server:
        recorder = BusRecorder(BusConfig(interface="remote", channel=server.url, fd=d.fd),
                               d.decode)
        rig = Rig(server.url, recorder, {}, drive, d.profile, d.fd, d.plant_args)
        try:
            return d.rows[name](rig)
        finally:
            for proc in rig.procs.values():
                stop_process(proc)
            recorder.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--drive", choices=[*DRIVES, "all"], default="odrive",
                    help="the emulated drive whose rows run (default odrive)")
    ap.add_argument("--only", action="append", default=[], metavar="NAME",
                    help="run only this row (repeatable): " + "; ".join(
                        f"{d}: {', '.join(spec.rows)}" for d, spec in DRIVES.items()))
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    drives = list(DRIVES) if args.drive == "all" else [args.drive]
    known = {name for d in drives for name in DRIVES[d].rows}
    unknown = [n for n in args.only if n not in known]
    if unknown:
        print(f"drive_campaign: unknown row {unknown} for --drive {args.drive}; choose from "
              f"{', '.join(repr(n) for n in sorted(known))}", file=sys.stderr)
        return 2
    results = []
    try:
        for drive in drives:
            for name in DRIVES[drive].rows:
                if args.only and name not in args.only:
                    continue
                ok, detail = run_row(drive, name)
                results.append({"drive": drive, "row": name, "passed": ok, "detail": detail})
                if not args.json:
                    print(f"| {drive} | {name} | {'pass' if ok else 'FAIL'} | {detail} |",
                          flush=True)
    except (CampaignError, ServerError) as err:
        print(f"drive_campaign: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(results, indent=2))
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
