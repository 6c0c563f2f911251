"""The emulated CiA 402 drives on a CAN bus: one :class:`~loader_rt.plant.cia402_drive.
EmulatedDrive` per ``[cia402.axes.*]`` node, each behind a ``canopen.LocalNode`` (the
upstream SDO server, PDO engine, NMT slave and heartbeat producer, EMCY producer) on
the drive's own EDS (:func:`loader_rt.canopen_net.object_dictionary`).

Clock-agnostic like :class:`~loader_rt.plant.node.VirtualLoader`: a sample at ``now_s``
(monotonic seconds from ``loader-rt plant``, the simulated clock of ``run --sim``)

1. runs the sticks from the last sample to ``now_s`` under the torque each drive holds;
2. drains the bus (``recv(timeout=0)``) into canopen (``Network.notify``), in order:
   NMT and SDO are canopen's (the SDO server answers at once, stamped ``now_s``); an
   RPDO is stored by canopen's PDO engine; the **SYNC** makes every OPERATIONAL drive
   sample its actual values into its TPDOs (sent at once) and then latch its RPDOs'
   controlword and target torque (:meth:`EmulatedDrive.sync`); another node's heartbeat
   is the heartbeat consumers' (0x1016) evidence;
3. checks each heartbeat consumer: the watched node's heartbeat (0x1016 sub 1: its id
   and time) older than the consumer time (counted from its first heartbeat, CiA 301)
   -> EMCY 0x8130 and the abort connection
   option code's reaction (0x6007: 3 quick stop, 2 disable voltage, 1 fault);
4. sends the heartbeats due (the boot-up message first, at the first sample or
   :meth:`EmulatedCia402.serve`; canopen's NMT slave asks for the rest through
   ``send_periodic``; :class:`loader_rt.canopen_net.WireNetwork` sends them here).

A fault (:meth:`EmulatedCia402.fail`) sends its EMCY (the code, the error register).
PDO mappings are checked as a drive checks them: an object its EDS does not mark
mappable, or one listed in ``refuse_mapping`` (a drive whose firmware cannot map it),
is refused with SDO abort 0x06040041.

:meth:`EmulatedCia402.serve` answers what waits on the bus without a sample: the
simulated world's hook while the link's SDO client waits at start-up (nothing else
runs in that thread; a real drive answers SDO between its control cycles).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections import Counter
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

from loader_rt.bus import make_frame
from loader_rt.canopen_net import LocalNode, SdoAbortedError, WireNetwork, object_dictionary
from loader_rt.cia402.config import Cia402Axis, cia402_config
from loader_rt.cia402.objects import (
    HEARTBEAT_BASE,
    SYNC_COB_ID,
    AbortConnection,
    MapEntry,
    Nmt,
    Obj,
)
from loader_rt.config import Profile
from loader_rt.errors import BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.plant.cia402_drive import EmulatedDrive
from loader_rt.plant.drive_node import loaded_axes
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams
from loader_rt.plant.held import HeldMaps
from loader_rt.plant.process import HaltHook, SampleHook

__all__ = ["HEARTBEAT_LOST", "MAPPING_REFUSED", "EmulatedCia402"]

HEARTBEAT_LOST = 0x8130
"""EMCY: life guard error or heartbeat error (CiA 301 table 21)."""
MAPPING_REFUSED = 0x06040041
"""SDO abort: object cannot be mapped to the PDO."""

SilenceHook = Callable[[float, Axis, int], bool]
"""``(now_s, axis, cob_id) -> True``: the drive's frame ``cob_id`` at ``now_s`` is lost."""

_MAP_INDICES = range(Obj.RPDO1_MAP, Obj.RPDO1_MAP + 0x200)
_TPDO_MAPS = range(Obj.TPDO1_MAP, Obj.TPDO1_MAP + 0x200)


class _Node:
    """One drive: its 402 model, its canopen LocalNode, its heartbeat consumer."""

    def __init__(self, drive: EmulatedDrive, local: Any, refuse: frozenset[int]) -> None:
        self.drive, self.local, self.refuse = drive, local, refuse
        self.cfg: Cia402Axis = drive.cfg
        self.consumer_tripped = False
        self.consumer_raw = 0
        """0x1016 sub 1 as written (``host id << 16 | consumer time in ms``)."""
        self.abort_option = AbortConnection.FAULT.value
        """0x6007 as written (the EDS default: fault)."""
        self.pdo_loaded = False

    @property
    def operational(self) -> bool:
        return bool(self.local.nmt.state == "OPERATIONAL")


class EmulatedCia402:
    """CiA 402 drives on ``bus``, one per axis of ``profile`` (module docstring).

    Parameters
    ----------
    profile
        A profile with ``[loader] protocol = "cia402"`` (its ``[cia402]`` is validated).
    bus
        An open python-can bus.
    pilot, axes, time_origin_s, observer, halt, after_sample
        As for :class:`~loader_rt.plant.node.VirtualLoader`.
    silence
        Drop outgoing frames (a lost heartbeat or TPDO).
    refuse_mapping
        Objects this drive cannot map into a PDO (a fault injection).
    rated_torque_mnm
        Per axis, the motor rated torque the drive holds when it differs from the profile.
    """

    def __init__(self, profile: Profile, bus: Any, *,
                 pilot: Mapping[Axis, PilotForce] | None = None,
                 axes: Sequence[Axis] | None = None, time_origin_s: float | None = None,
                 observer: Callable[[Axis, float, float, float], None] | None = None,
                 halt: HaltHook | None = None, after_sample: SampleHook | None = None,
                 silence: SilenceHook | None = None, refuse_mapping: Collection[int] = (),
                 rated_torque_mnm: Mapping[Axis, int] | None = None) -> None:
        config = cia402_config(profile)
        self.profile, self.bus = profile, bus
        self.observer, self.halt, self.after_sample = observer, halt, after_sample
        self.silence = silence
        self.period_s = profile.loader.sample_period_s
        frames = profile.period_s / self.period_s
        if abs(frames - round(frames)) > 1e-6:
            raise ConfigError(f"the emulated CiA 402 drive needs whole loader samples per frame "
                              f"(SYNC on a sample): period_s {profile.period_s:g} s is "
                              f"{frames:.4g} x loader.sample_period_s {self.period_s:g} s")
        per_sample = max(1, math.ceil(self.period_s * profile.loader.inner_rate_hz - 1e-9))
        self.inner_step_s = self.period_s / per_sample
        chosen = loaded_axes(profile, axes, pilot)
        pilots = dict(pilot or {})
        self.network = WireNetwork(self._send)
        self.maps = HeldMaps()
        """The held-law maps of these drives' sticks (the plant's, bounded)."""
        self._now_s = 0.0
        self._nodes: dict[Axis, _Node] = {}
        for ax in chosen:
            cfg = config.axes[ax]
            params = dataclasses.replace(
                PlantParams.from_config(profile.axis(ax), profile.loader),
                inner_step_s=self.inner_step_s, force_limit_n=math.inf,
                slew_limit_n_per_s=math.inf)
            drive = EmulatedDrive(cfg, params, pilots.get(ax, ZERO_PILOT),
                                  rated_torque_mnm=(rated_torque_mnm or {}).get(ax))
            local: Any = LocalNode(cfg.node_id, object_dictionary(cfg.node_id))
            node = _Node(drive, local, frozenset(refuse_mapping))
            local.add_read_callback(lambda node=node, **kw: self._read(node, **kw))
            local.add_write_callback(lambda node=node, **kw: self._write(node, **kw))
            self.network.add_node(local)
            self._nodes[ax] = node
        self._rx_ids = frozenset(base + n.cfg.node_id for n in self._nodes.values()
                                 for base in (0x80, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700))
        self._origin_s = time_origin_s
        self._last_rel: float | None = None
        self.rx_errors: Counter[str] = Counter()
        self.rx_frames = self.rx_commands = self.tx_frames = 0
        self.samples = 0
        self.last_sample_s: float | None = None
        self.emcy_sent: list[tuple[Axis, int]] = []
        self._booted = False
        self._own_nodes = frozenset(n.cfg.node_id for n in self._nodes.values())
        self._heartbeats: dict[int, float] = {}
        """Node id -> when its heartbeat last came (the heartbeat consumers' evidence)."""
        for n in self._nodes.values():  # power-up: boot-up message, pre-operational
            n.local.nmt.state = "PRE-OPERATIONAL"

    # ------------------------------------------------------------------ public
    @property
    def axes(self) -> tuple[Axis, ...]:
        return tuple(self._nodes)

    @property
    def rx_ids(self) -> frozenset[int]:
        """Every id a drive here sends (the log marks them received by the host)."""
        return self._rx_ids

    def drive(self, axis: Axis) -> EmulatedDrive:
        """The emulated drive of ``axis`` (its state, for tests and views)."""
        return self._node(axis).drive

    def local_node(self, axis: Axis) -> Any:
        """The drive's ``canopen.LocalNode`` (its object dictionary, NMT state)."""
        return self._node(axis).local

    def _node(self, axis: Axis) -> _Node:
        try:
            return self._nodes[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this emulated "
                              "CiA 402 drive") from None

    def set_pilot(self, axis: Axis, pilot: PilotForce) -> None:
        self.drive(axis).pilot = pilot

    def fail(self, axis: Axis, code: int) -> None:
        """A drive fault with error code ``code`` now (FAULT, its EMCY sent)."""
        node = self._node(axis)
        node.drive.fail(code, self._last_rel)
        self._emcy(node, code)

    def plant_time(self, now_s: float) -> float:
        return now_s - (self._origin_s if self._origin_s is not None else now_s)

    def trace_quantisers(self) -> dict[Axis, tuple[Callable[[float], float],
                                                   Callable[[float], float]]]:
        """Per axis, position and force as the drive's TPDOs carry them."""
        def pair(n: _Node) -> tuple[Callable[[float], float], Callable[[float], float]]:
            u = n.cfg.units
            return (lambda x: u.position_m(u.increments(x)),
                    lambda f: u.force_n(u.permille(f)))
        return {ax: pair(n) for ax, n in self._nodes.items()}

    # ------------------------------------------------------------------ samples
    def sample(self, now_s: float) -> None:
        """One sample at ``now_s`` (module docstring)."""
        if self.halt is not None and self.halt(now_s):
            self.last_sample_s = now_s
            return
        self._now_s = now_s
        if self._origin_s is None:
            self._origin_s = now_s
        self._boot()
        t_rel = now_s - self._origin_s
        t0 = self._last_rel if self._last_rel is not None else t_rel
        if t_rel > t0:
            for n in self._nodes.values():
                n.drive.advance(t0, t_rel, self.maps)
        self._last_rel = t_rel
        self._receive(t_rel)
        self._consume(t_rel)
        self.network.due(t_rel)
        if self.observer is not None:
            for ax, n in self._nodes.items():
                self.observer(ax, now_s, n.drive.stick.position_m, n.drive.force_n())
        self.samples += 1
        self.last_sample_s = now_s
        if self.after_sample is not None:
            self.after_sample(now_s)

    def run_samples(self, times_s: Sequence[float], *,
                    before_send: Callable[[float], None] | None = None,
                    after_send: Callable[[float], None] | None = None) -> None:
        """:meth:`sample` at each of ``times_s``; ``before_send`` before each sample (its
        frames are stamped with it), ``after_send`` after one that sent some."""
        for t in times_s:
            sent = self.tx_frames
            if before_send is not None:
                before_send(t)
            self.sample(t)
            if after_send is not None and self.tx_frames != sent:
                after_send(t)

    def serve(self) -> None:
        """Answer what waits on the bus now, without a sample (SDO, NMT)."""
        self._boot()
        self._receive(self._last_rel if self._last_rel is not None else 0.0)

    def _boot(self) -> None:
        """Power-up, once: the boot-up message (CiA 301), pre-operational."""
        if not self._booted:
            self._booted = True
            for n in self._nodes.values():
                self._send(HEARTBEAT_BASE + n.cfg.node_id, bytes([Nmt.BOOT_UP]))

    # ------------------------------------------------------------------ receive
    def _receive(self, t_rel: float) -> None:
        recv, notify = self.bus.recv, self.network.notify
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
                continue
            self.rx_frames += 1
            can_id, data = frame.arbitration_id, bytearray(frame.data)
            if can_id == SYNC_COB_ID:
                self._sync(t_rel)
                continue
            if can_id & ~0x7F == HEARTBEAT_BASE and can_id & 0x7F not in self._own_nodes:
                self._heartbeats[can_id & 0x7F] = t_rel  # a producer the consumers watch
                continue
            self.rx_commands += 1
            try:
                notify(can_id, data, t_rel)
            except (ValueError, struct.error, KeyError):  # a malformed frame for canopen
                self.rx_errors["malformed"] += 1
            if can_id == 0:
                self._nmt_changed()

    def _nmt_changed(self) -> None:
        """Entering OPERATIONAL, a drive takes the PDO mapping the host configured over
        SDO into canopen's PDO engine (its own object dictionary, read locally)."""
        for n in self._nodes.values():
            if n.operational and not n.pdo_loaded:
                n.local.rpdo.read()
                n.local.tpdo.read()
                n.pdo_loaded = True
            elif not n.operational:
                n.pdo_loaded = False

    def _sync(self, t_rel: float) -> None:
        for n in self._nodes.values():
            if not n.operational or not n.pdo_loaded:
                continue
            values: dict[int, int] = {}
            for pdo in n.local.rpdo.map.values():
                if pdo.enabled and pdo.is_received:
                    for var in pdo.map:
                        values[var.index] = var.raw
            if Obj.MODES_OF_OPERATION in values:
                n.drive.mode = values[Obj.MODES_OF_OPERATION]
            got = n.drive.sync(values.get(Obj.CONTROLWORD), values.get(Obj.TARGET_TORQUE), t_rel)
            actual = {Obj.STATUSWORD: got.statusword, Obj.POSITION_ACTUAL: got.position_inc,
                      Obj.VELOCITY_ACTUAL: got.velocity_units,
                      Obj.TORQUE_ACTUAL: got.torque_permille, Obj.MODES_DISPLAY: got.mode_display,
                      Obj.ERROR_CODE: n.drive.error_code}
            for pdo in n.local.tpdo.map.values():
                if pdo.enabled and pdo.trans_type is not None and 1 <= pdo.trans_type <= 240:
                    for var in pdo.map:
                        var.raw = actual.get(var.index, 0)
                    pdo.transmit()

    def _consume(self, t_rel: float) -> None:
        """The heartbeat consumer (0x1016 sub 1: host id << 16 | time in ms)."""
        for n in self._nodes.values():
            raw = n.consumer_raw
            limit_ms, watched = raw & 0xFFFF, (raw >> 16) & 0x7F
            last = self._heartbeats.get(watched)
            if not limit_ms or last is None:  # (monitoring starts at its first heartbeat)
                continue
            late = t_rel - last > limit_ms * 1e-3 + 1e-9
            if late and not n.consumer_tripped:
                n.consumer_tripped = True
                self._emcy(n, HEARTBEAT_LOST)
                self._lost(n, t_rel)
            elif not late:
                n.consumer_tripped = False

    def _lost(self, n: _Node, t_rel: float) -> None:
        option = n.abort_option
        if option == AbortConnection.QUICK_STOP:
            n.drive.quick_stop(t_rel)
        elif option == AbortConnection.DISABLE_VOLTAGE:
            n.drive.disable_voltage(t_rel)
        elif option == AbortConnection.FAULT:
            n.drive.fail(HEARTBEAT_LOST, t_rel)

    # ------------------------------------------------------------------ the object dictionary
    def _read(self, n: _Node, *, index: int, subindex: int, od: Any) -> int | None:
        d = n.drive
        if index == Obj.STATUSWORD:
            return d.statusword()
        if index == Obj.MODES_DISPLAY:
            return d.mode
        if index == Obj.ERROR_CODE:
            return d.error_code
        if index == Obj.MOTOR_RATED_TORQUE:
            return d.rated_torque_mnm
        if index == Obj.MAX_TORQUE:
            return d.max_torque_permille
        if index == Obj.TORQUE_ACTUAL:
            return d.torque_permille()
        if index in (Obj.POSITION_ACTUAL, Obj.VELOCITY_ACTUAL):
            a = d.actuals()
            return a.position_inc if index == Obj.POSITION_ACTUAL else a.velocity_units
        return None

    def _write(self, n: _Node, *, index: int, subindex: int, od: Any, data: bytes) -> None:
        d = n.drive
        if (index in _MAP_INDICES or index in _TPDO_MAPS) and subindex >= 1:
            entry = MapEntry.parse(int.from_bytes(data, "little"))
            self._check_mapping(n, entry)
            return
        value = od.decode_raw(data)
        if index == Obj.CONTROLWORD:
            d.command(value, self._last_rel or 0.0)
        elif index == Obj.MODES_OF_OPERATION:
            d.mode = value
        elif index == Obj.TARGET_TORQUE:
            d.target_permille = value
        elif index == Obj.MAX_TORQUE:
            d.max_torque_permille = value
        elif index == Obj.MOTOR_RATED_TORQUE:
            d.rated_torque_mnm = value
        elif index == Obj.CONSUMER_HEARTBEAT_TIME and subindex == 1:
            n.consumer_raw = value
            n.consumer_tripped = False
        elif index == Obj.ABORT_CONNECTION_OPTION:
            n.abort_option = value

    def _check_mapping(self, n: _Node, entry: MapEntry) -> None:
        if entry.object_index == 0:
            return
        od = n.local.object_dictionary
        try:
            obj = od.get_variable(entry.object_index, entry.subindex)
        except KeyError:
            obj = None
        if obj is None or not obj.pdo_mappable or entry.object_index in n.refuse \
                or entry.bits != len(obj):
            raise SdoAbortedError(MAPPING_REFUSED)

    # ------------------------------------------------------------------ send
    def _emcy(self, n: _Node, code: int) -> None:
        n.local.emcy.send(code, 0x01)  # error register bit 0: generic error
        self.emcy_sent.append((n.cfg.axis, code))

    def _send(self, can_id: int, data: bytes) -> None:
        if self.silence is not None:
            for ax, n in self._nodes.items():
                if can_id & 0x7F == n.cfg.node_id and self.silence(self._now_s, ax, can_id):
                    return
        try:
            self.bus.send(make_frame(can_id, data, timestamp=self._now_s))
        except Exception as err:  # python-can backends raise their own error types
            raise BusError(f"emulated CiA 402 drive cannot send 0x{can_id:03x}: {err}") from err
        self.tx_frames += 1
