"""CiA 402 servo drives over CANopen behind the wire seam
(:class:`loader_rt.runtime.link.LoaderLink`), on the ``canopen`` package.

One drive per axis (``[cia402.axes.*]``, :mod:`loader_rt.cia402.config`) in cyclic
synchronous torque mode: the feel computer closes the loop (legacy and compensated
force commands); the link turns each force into a target torque and synthesises a
:class:`~loader_rt.messages.LoaderState` from the drive's TPDOs.

**Start-up** (:meth:`Cia402Link.start`, before the first frame: nothing engages until
it is done), per drive, over upstream SDO (a :class:`~loader_rt.canopen_net.PumpedNode`
whose client reads this link's own bus while it waits; in the simulated world the
in-process drive answers first, ``peer``): NMT pre-operational; the device type
(0x1000, profile 402) and CST support (0x6502 bit 9) read; the motor rated torque
(0x6076) read back and held against the profile's (the force factor rests on it);
max torque (0x6072) written and read back; the PDOs configured with canopen's PDO maps and read
back (RPDO1: controlword 0x6040 + target torque 0x6071; TPDO1: statusword 0x6041 +
position 0x6064; TPDO2: velocity 0x606C + torque actual 0x6077; every one on SYNC,
transmission type 1; the drive's other PDOs disabled); the drive's heartbeat producer
(0x1017), its heartbeat consumer on the host (0x1016 sub 1) and its loss reaction
(0x6007 = 3, quick stop) written; modes of operation 0x6060 = 10 and its display
0x6061 read back; NMT start. Any refusal (an SDO abort, no answer, a value that
does not read back) is one :class:`~loader_rt.errors.DriveRefusedError` line naming
the drive, the object and the drive's answer, before anything engages.

**Every frame** (:meth:`publish`): per drive the RPDO (this frame's controlword and
target torque), then the **SYNC** (the daemon is the SYNC producer: the frame instant
is the SYNC instant) and the host's heartbeat (``0x700 + host_node_id``, state
OPERATIONAL), all in one flush. The drive latches the RPDO on that SYNC and samples
its TPDOs on it: the state read this frame is the stick at the SYNC, and the command
computed from it acts from the next SYNC, the paper's one-frame delay.

**The drive's word**: engaged = OPERATION ENABLED (statusword, TPDO1) while the
supervision asked for it; a fault = statusword bit 3, the EMCY code named in a note
(:func:`loader_rt.cia402.objects.emcy_text`); QUICK STOP ACTIVE (the drive's reaction
to a lost host heartbeat) a latched watchdog. No state reaches the loop without both
TPDOs of this SYNC and a drive heartbeat younger than ``state_timeout_s`` (so a lost
heartbeat or TPDO is SAFE within the supervision's frames).

**Control**: ENGAGE walks the state machine one transition a SYNC (SWITCH ON DISABLED
-> READY TO SWITCH ON -> SWITCHED ON -> OPERATION ENABLED); a transition not taken
within :data:`WALK_FRAMES` is noted with the statusword named. DISENGAGE -> SHUTDOWN
(READY TO SWITCH ON, no torque). REARM (the re-arm policy only) -> fault reset
(controlword bit 7, a rising edge) from FAULT, DISABLE VOLTAGE from QUICK STOP ACTIVE.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from loader_rt.bus import Bus, recv_frame
from loader_rt.canopen_net import (
    EmcyError,
    PumpedNode,
    SdoAbortedError,
    SdoCommunicationError,
    WireNetwork,
    object_dictionary,
)
from loader_rt.cia402.config import Cia402Axis, Cia402Config
from loader_rt.cia402.objects import (
    CST_SUPPORTED_BIT,
    CYCLIC_SYNCHRONOUS_TORQUE,
    ENABLE_WALK,
    HEARTBEAT_BASE,
    RPDO1,
    SW_FAULT,
    SYNCHRONOUS,
    TPDO1,
    TPDO2,
    Command,
    MapEntry,
    Nmt,
    Obj,
    State,
    emcy_text,
    object_name,
    state_of,
    statusword_text,
)
from loader_rt.config import Profile
from loader_rt.errors import BusReceiveError, DriveRefusedError
from loader_rt.feel.supervision import Law
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState
from loader_rt.rates import RatePlan
from loader_rt.runtime.drive_link import DriveLink
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.link import AxisCommand, AxisReception, HostStatus, LinkNote
from loader_rt.runtime.wire import FrameSink

WALK_FRAMES = 3
"""A state-machine transition not taken within this many SYNCs is a refusal (noted)."""

RX_ERROR_KINDS = ("foreign", "stale", "flood_deferred", "error_frame", "malformed",
                  "heartbeat_lost", "tpdo_lost", "recv_failed")
"""Keys of :attr:`Cia402Link.rx_errors`."""

Peer = Callable[[], None]
"""The in-process drive's answer hook (the simulated world): run it while SDO waits."""

_MAPS = (("RPDO1", "rpdo", 1, RPDO1), ("TPDO1", "tpdo", 1, TPDO1), ("TPDO2", "tpdo", 2, TPDO2))


class _Drive:
    """One axis's drive: its canopen node, what was sent, what it said."""

    def __init__(self, cfg: Cia402Axis, rec: AxisReception, node: Any) -> None:
        self.cfg, self.rec, self.node = cfg, rec, node
        self.label = f"{cfg.axis.label} (node {cfg.node_id})"
        self.controlword = int(Command.SHUTDOWN)
        self.target_permille = 0
        self.want_engaged = False
        self.reset_pending = False
        self.statusword: int | None = None
        self.tpdo1: tuple[int, int, float] | None = None
        """(statusword, position increments, stamp) of the latest SYNC, until paired."""
        self.tpdo2: tuple[int, int, float] | None = None
        """(velocity, torque actual, stamp) of the same SYNC."""
        self.heartbeat_s: float | None = None
        self.heartbeat_state: int | None = None
        self.last_emcy: EmcyError | None = None
        self.walk_state: State | None = None
        self.walk_frames = 0
        self.walk_noted = False


class Cia402Link(DriveLink):
    """The loader as CiA 402 drives on one python-can bus speak CANopen (module docstring).

    Parameters
    ----------
    bus, config, plan
        The open bus, the profile's validated CiA 402 section, its rate plan.
    profile
        The profile (its state timeout, receive budget).
    now, wall_clock, sink
        As for :class:`~loader_rt.runtime.dbc_link.DbcLink`.
    peer
        The in-process drive's answer hook while an SDO transfer waits (the simulated
        world); None: the link waits on its bus (another process, a real drive).
    """

    def __init__(self, bus: Bus, config: Cia402Config, plan: RatePlan, profile: Profile, *,
                 now: Callable[[], float], wall_clock: Callable[[], float] | None = None,
                 sink: FrameSink | None = None, peer: Peer | None = None) -> None:
        super().__init__(bus, profile, now=now, wall_clock=wall_clock, sink=sink)
        self.config, self.plan, self.peer = config, plan, peer
        self._immediate = True  # start-up: every frame goes at once (SDO waits on it)
        self._frame_now = 0.0
        self.network = WireNetwork(self._send)
        self._drives: dict[Axis, _Drive] = {}
        for ax, rec in self._axes.items():
            cfg = config.axes[ax]
            node: Any = PumpedNode(cfg.node_id, object_dictionary(cfg.node_id), self._pump)
            self.network.add_node(node)
            d = _Drive(cfg, rec, node)
            node.emcy.add_callback(functools.partial(self._emcy, d))
            self.network.subscribe(HEARTBEAT_BASE + cfg.node_id,
                                   functools.partial(self._heartbeat, d))
            self._drives[ax] = d
        self._own_ids = {0x200 + d.cfg.node_id for d in self._drives.values()} | {
            0x600 + d.cfg.node_id for d in self._drives.values()} | {
            HEARTBEAT_BASE + config.host_node_id}
        self.started = False

    # ------------------------------------------------------------------ wire
    def _send(self, can_id: int, data: bytes) -> None:
        self._out.add(can_id, data)
        if self._immediate:
            self._notes.extend(self._out.flush(self.bus))

    def _pump(self, left_s: float) -> None:
        """While an SDO transfer waits: the peer answers, then our bus is read."""
        if self.peer is not None:
            self.peer()
        wall = self._wall_clock() if self._wall_clock is not None else None
        timeout = 0.0 if self.peer is not None else min(left_s, 0.01)
        try:
            frame = recv_frame(self.bus, timeout)
        except BusReceiveError:
            self.rx_errors["recv_failed"] += 1
            return
        while frame is not None:
            self._frame(frame, self._now(), wall)
            try:
                frame = recv_frame(self.bus, 0.0)
            except BusReceiveError:
                self.rx_errors["recv_failed"] += 1
                return

    def _note(self, d: _Drive, text: str) -> None:
        self._notes.append(LinkNote(LoopEventKind.DRIVE, f"{d.label}: {text}"))

    # ------------------------------------------------------------------ start-up
    def start(self) -> None:
        """Configure every drive over SDO (module docstring); ``DriveRefusedError``."""
        for d in self._drives.values():
            self._configure(d)
        for d in self._drives.values():
            d.node.nmt.state = "OPERATIONAL"
        self._immediate = False
        self.started = True

    def _refuse(self, d: _Drive, what: str, err: Exception | str) -> DriveRefusedError:
        why = err if isinstance(err, str) else (
            f"SDO abort: {err}" if isinstance(err, SdoAbortedError)
            else f"no SDO answer ({err}): is the drive on the bus at node id "
                 f"{d.cfg.node_id} and the bus's bit rate?")
        return DriveRefusedError(f"drive {d.label} refused {what}: {why}")

    def _read(self, d: _Drive, index: int, sub: int | None = None) -> int:
        var = d.node.sdo[index] if sub is None else d.node.sdo[index][sub]
        try:
            return int(var.raw)
        except (SdoAbortedError, SdoCommunicationError) as err:
            raise self._refuse(d, f"a read of {object_name(index)}", err) from None

    def _write(self, d: _Drive, index: int, value: int, sub: int | None = None) -> None:
        var = d.node.sdo[index] if sub is None else d.node.sdo[index][sub]
        try:
            var.raw = value
        except (SdoAbortedError, SdoCommunicationError) as err:
            raise self._refuse(d, f"{object_name(index)} = {value}", err) from None

    def _configure(self, d: _Drive) -> None:
        cfg, node = d.cfg, d.node
        node.nmt.state = "PRE-OPERATIONAL"
        device = self._read(d, Obj.DEVICE_TYPE)
        if device & 0xFFFF != 402:
            raise self._refuse(d, "to be a servo drive", f"device type 0x{device:08X} is not "
                               "CiA 402 (0x1000 low word 402)")
        if not self._read(d, Obj.SUPPORTED_DRIVE_MODES) & CST_SUPPORTED_BIT:
            raise self._refuse(d, "cyclic synchronous torque",
                               "0x6502 supported drive modes has no CST (bit 9)")
        rated = self._read(d, Obj.MOTOR_RATED_TORQUE)
        if rated != cfg.units.rated_torque_mnm:
            raise self._refuse(d, "the profile's torque factor", f"0x6076 motor rated torque is "
                               f"{rated} mNm, the profile says rated_torque_mnm "
                               f"{cfg.units.rated_torque_mnm} (set it on the drive's own tool, "
                               "or correct the profile)")
        self._write(d, Obj.MAX_TORQUE, cfg.max_torque_permille)
        limit = self._read(d, Obj.MAX_TORQUE)
        if limit != cfg.max_torque_permille:
            raise self._refuse(d, "the profile's torque limit", f"0x6072 max torque reads back "
                               f"{limit} per mille after {cfg.max_torque_permille} (the drive's "
                               "own peak limit?): lower max_torque_permille")
        self._pdos(d)
        self._write(d, Obj.PRODUCER_HEARTBEAT_TIME, cfg.heartbeat_ms)
        self._write(d, Obj.CONSUMER_HEARTBEAT_TIME,
                    self.config.host_node_id << 16 | cfg.consumer_time_ms, 1)
        self._write(d, Obj.ABORT_CONNECTION_OPTION, int(cfg.abort_connection))
        self._write(d, Obj.MODES_OF_OPERATION, CYCLIC_SYNCHRONOUS_TORQUE)
        shown = self._read(d, Obj.MODES_DISPLAY)
        if shown != CYCLIC_SYNCHRONOUS_TORQUE:
            raise self._refuse(d, "cyclic synchronous torque", f"0x6061 modes of operation "
                               f"display reads {shown} after 0x6060 = 10")
        d.statusword = self._read(d, Obj.STATUSWORD)
        self._note(d, f"configured: CST, {statusword_text(d.statusword)}, heartbeat "
                      f"{cfg.heartbeat_ms} ms, consumer {cfg.consumer_time_ms} ms on host node "
                      f"{self.config.host_node_id} -> {cfg.abort_connection.name.lower()}")

    def _pdos(self, d: _Drive) -> None:
        """RPDO1, TPDO1, TPDO2 mapped, on SYNC; the drive's other PDOs disabled; read back."""
        node = d.node
        wanted = {(kind, num): entries for _, kind, num, entries in _MAPS}
        for kind in ("rpdo", "tpdo"):
            for num, pdo in getattr(node, kind).map.items():
                entries = wanted.get((kind, num))
                pdo.clear()
                pdo.cob_id = pdo.predefined_cob_id
                pdo.enabled = entries is not None
                pdo.trans_type = SYNCHRONOUS
                for e in entries or ():
                    pdo.add_variable(e.object_index, e.subindex, e.bits)
                name = f"{kind.upper()}{num}"
                try:
                    pdo.save()
                except (SdoAbortedError, SdoCommunicationError) as err:
                    objects = ", ".join(object_name(e.object_index) for e in entries or ())
                    raise self._refuse(d, f"the {name} mapping ({objects or 'disabled'})",
                                       err) from None
        try:  # read back with upstream's client: what the drive holds is what we meant
            node.rpdo.read()
            node.tpdo.read()
        except (SdoAbortedError, SdoCommunicationError) as err:
            raise self._refuse(d, "a read-back of its PDO mapping", err) from None
        for name, kind, num, entries in _MAPS:
            pdo = getattr(node, kind)[num]
            got = tuple(MapEntry(v.index, v.subindex, v.length) for v in pdo.map)
            if not pdo.enabled or got != entries or pdo.trans_type != SYNCHRONOUS:
                raise self._refuse(d, f"the {name} mapping", f"it reads back as "
                                   f"{[object_name(e.object_index) for e in got]}, transmission type "
                                   f"{pdo.trans_type}, enabled {pdo.enabled}")
        node.tpdo[1].add_callback(lambda m, d=d: self._tpdo(d, 1, m))
        node.tpdo[2].add_callback(lambda m, d=d: self._tpdo(d, 2, m))

    # ------------------------------------------------------------------ send
    def publish(self, status: HostStatus) -> Sequence[LinkNote]:
        if not self.started:
            self.start()
        for d in self._drives.values():
            pdo = d.node.rpdo[1]
            pdo.map[0].raw = d.controlword
            pdo.map[1].raw = d.target_permille
            pdo.transmit()
        self.network.sync.transmit()
        self.network.send_message(HEARTBEAT_BASE + self.config.host_node_id,
                                  bytes([Nmt.OPERATIONAL]))
        return [*self.take_notes(), *self.flush()]

    def announce_stopped(self, status: HostStatus) -> Sequence[LinkNote]:
        return self.flush()  # the drives are disabled (SHUTDOWN): that says it

    def command(self, frame: int, cmd: AxisCommand) -> bool:
        d = self._drives[cmd.axis]
        if cmd.law is not Law.NONE:
            d.target_permille = d.cfg.units.permille(cmd.f_n)
        self._control(d, cmd.control)
        d.controlword = self._controlword(d)
        return True

    def _control(self, d: _Drive, control: ControlRequest | None) -> None:
        if control is ControlRequest.ENGAGE:
            d.want_engaged = True
        elif control is ControlRequest.DISENGAGE:
            d.want_engaged = False
        elif control is ControlRequest.REARM:
            d.reset_pending = True

    def _controlword(self, d: _Drive) -> int:
        """This SYNC's controlword: a fault reset edge, the walk, or SHUTDOWN."""
        st = state_of(d.statusword) if d.statusword is not None else None
        if d.reset_pending:
            if st is State.FAULT and d.controlword & 0x80 == 0:
                d.reset_pending = False
                return int(Command.FAULT_RESET)
            if st is State.QUICK_STOP_ACTIVE:
                d.reset_pending = False
                return int(Command.DISABLE_VOLTAGE)
            if st not in (State.FAULT, State.QUICK_STOP_ACTIVE):
                d.reset_pending = False
        if st in (State.FAULT, State.QUICK_STOP_ACTIVE, None) or not d.want_engaged:
            return int(Command.SHUTDOWN)  # (QUICK STOP ACTIVE and FAULT hold under it)
        return int(ENABLE_WALK.get(st, Command.SHUTDOWN))

    def _units(self) -> Iterable[Any]:
        return self._drives.values()

    def _frame(self, frame: Any, now: float, wall: float | None) -> None:
        if frame.is_extended_id or frame.is_remote_frame:
            return
        stamp = frame.timestamp if wall is not None and frame.timestamp > 0.0 else now
        can_id, data = frame.arbitration_id, bytearray(frame.data)
        if self.sink is not None:
            self.sink(can_id, bytes(data), frame.timestamp if wall is not None else now, True)
        if can_id in self._own_ids or can_id == 0x080:
            self.rx_errors["foreign"] += 1  # a second host: our RPDO, SDO, SYNC, heartbeat
            for d in self._drives.values():
                if can_id & 0x7F in (d.cfg.node_id, self.config.host_node_id, 0):
                    d.rec.foreign = True
                    d.rec.foreign_count += 1
            return
        self._frame_now = stamp
        try:
            self.network.notify(can_id, data, stamp)
        except (ValueError, KeyError, IndexError) as err:  # canopen's decode of a bad frame
            self.rx_errors["malformed"] += 1
            self.rx_info[type(err).__name__] += 1

    def _tpdo(self, d: _Drive, num: int, pdo: Any) -> None:
        if len(pdo.data) < 6:
            self.rx_errors["malformed"] += 1
            return
        a, b = pdo.map[0].raw, pdo.map[1].raw
        if num == 1:
            if d.tpdo1 is not None:  # the last SYNC's TPDO2 never came
                self.rx_errors["tpdo_lost"] += 1
            d.tpdo1, d.tpdo2 = (a, b, self._frame_now), None
            d.rec.frame_times_s.append(self._frame_now)
        elif d.tpdo1 is not None:  # (a TPDO2 without its TPDO1: that SYNC is lost)
            d.tpdo2 = (a, b, self._frame_now)
        else:
            self.rx_errors["tpdo_lost"] += 1

    def _heartbeat(self, d: _Drive, can_id: int, data: bytearray, stamp: float) -> None:
        if not data:
            self.rx_errors["malformed"] += 1
            return
        state = data[0] & 0x7F
        if d.heartbeat_state is not None and state != d.heartbeat_state:
            self._note(d, f"NMT {_nmt_name(d.heartbeat_state)} -> {_nmt_name(state)}")
        d.heartbeat_s, d.heartbeat_state = stamp, state

    def _emcy(self, d: _Drive, err: EmcyError) -> None:
        d.last_emcy = err if err.code else None
        self._note(d, f"{emcy_text(err.code)}, error register 0x{err.register:02X}"
                   + (f"; {statusword_text(d.statusword)}" if d.statusword is not None else ""))

    def _settle(self, d: _Drive, now: float, wall: float | None) -> None:
        """This frame's state of ``d``: both TPDOs of one SYNC (they may straddle two
        frames on a real bus), a fresh heartbeat."""
        if d.tpdo1 is None or d.tpdo2 is None:
            return
        tpdo1, tpdo2 = d.tpdo1, d.tpdo2
        d.tpdo1 = d.tpdo2 = None
        self._walked(d, tpdo1[0])
        ref = wall if wall is not None else now
        stamp = tpdo1[2]
        age = max(0.0, ref - stamp)
        if age > self._timeout:
            d.rec.stale_count += 1
            self.rx_errors["stale"] += 1
            return
        if d.heartbeat_s is None or ref - d.heartbeat_s > self._timeout \
                or d.heartbeat_state != Nmt.OPERATIONAL:
            self.rx_errors["heartbeat_lost"] += 1
            return
        d.rec.state, d.rec.state_time_s = self._state(d, tpdo1, tpdo2), now - age

    def _walked(self, d: _Drive, sw: int) -> None:
        """The statusword of this SYNC: a fault appearing, a walk that stalls."""
        old = d.statusword
        d.statusword = sw
        st = state_of(sw)
        if sw & SW_FAULT and (old is None or not old & SW_FAULT):
            self._note(d, f"fault: {statusword_text(sw)}"
                       + (f", last {emcy_text(d.last_emcy.code)}" if d.last_emcy else ""))
        walking = d.want_engaged and st in ENABLE_WALK and st is not State.OPERATION_ENABLED
        if st is None or not walking or st is not d.walk_state:
            d.walk_state, d.walk_frames, d.walk_noted = st, 0, False
            return
        d.walk_frames += 1
        if d.walk_frames >= WALK_FRAMES and not d.walk_noted:
            d.walk_noted = True
            cmd = ENABLE_WALK[st]  # (walking: st is in the walk)
            self._note(d, f"refused {cmd.name.replace('_', ' ')} (controlword "
                          f"0x{int(cmd):04X}) for {d.walk_frames} SYNCs: {statusword_text(sw)}")

    def _state(self, d: _Drive, tpdo1: tuple[int, int, float],
               tpdo2: tuple[int, int, float]) -> LoaderState:
        u = d.cfg.units
        sw, pos, _ = tpdo1
        vel, torque, _ = tpdo2
        st = state_of(sw)
        return LoaderState(d.cfg.axis, u.position_m(pos), u.velocity_m_per_s(vel),
                           u.force_n(torque), st is State.OPERATION_ENABLED and d.want_engaged,
                           CommandMode.LEGACY, bool(sw & SW_FAULT),
                           st is State.QUICK_STOP_ACTIVE)


def _nmt_name(state: int) -> str:
    try:
        return Nmt(state).name
    except ValueError:
        return str(state)


__all__ = ["RX_ERROR_KINDS", "WALK_FRAMES", "Cia402Link", "Peer"]
