"""The emulated CiA 402 drives on a CAN bus: one :class:`~loader_rt.plant.cia402_drive.
EmulatedDrive` per ``[cia402.axes.*]`` node, each behind a ``canopen.LocalNode`` (the
upstream SDO server, PDO engine, NMT slave and heartbeat producer, EMCY producer) on
the drive's own EDS (:func:`loader_rt.canopen_net.object_dictionary`).

Clock-agnostic, on the emulated drives' shared sample loop
(:class:`~loader_rt.plant.drive_node.DriveNode`, one control period per sample): a
sample at ``now_s`` (monotonic seconds from ``loader-rt plant``, the simulated clock
of ``run --sim``)

1. runs the sticks from the last sample to ``now_s`` under the torque each drive holds
   (the plant's held-law maps);
2. takes the frames the bus holds (``recv(timeout=0)``), in order, into canopen
   (``Network.notify``):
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
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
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
from loader_rt.errors import BusClosedError, BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.plant.cia402_drive import EmulatedDrive
from loader_rt.plant.drive_node import DriveNode, loaded_axes
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams, PlantState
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
    """One drive: its 402 model, its canopen LocalNode, its heartbeat consumer (the
    :class:`~loader_rt.plant.drive_node.DriveUnit` of the shared sample loop)."""

    def __init__(self, drive: EmulatedDrive, local: Any, refuse: frozenset[int],
                 maps: HeldMaps, consume: Callable[[_Node, float], None]) -> None:
        self.drive, self.local, self.refuse = drive, local, refuse
        self._maps, self._consume = maps, consume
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

    @property
    def stick(self) -> PlantState:
        return self.drive.stick

    def control_period(self, t0_s: float, t1_s: float) -> None:
        """The stick under the torque the drive holds (the plant's held-law maps)."""
        self.drive.advance(t0_s, t1_s, self._maps)

    def check(self, t_s: float) -> None:
        """The heartbeat consumer's check (0x1016 sub 1)."""
        self._consume(self, t_s)

    def force_n(self) -> float:
        return self.drive.force_n()


class EmulatedCia402(DriveNode[_Node]):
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
        super().__init__(profile, bus, time_origin_s=time_origin_s, observer=observer,
                         halt=halt, after_sample=after_sample, stamped=False)
        self.silence = silence
        frames = profile.period_s / self.period_s
        if abs(frames - round(frames)) > 1e-6:
            raise ConfigError(f"the emulated CiA 402 drive needs whole loader samples per frame "
                              f"(SYNC on a sample): period_s {profile.period_s:g} s is "
                              f"{frames:.4g} x loader.sample_period_s {self.period_s:g} s")
        # the plant integrates at the inner rate; the drive holds its torque from SYNC to
        # SYNC, so the stick moves a whole sample at a time by the held law's maps
        self.inner_step_s = self.control_step_s
        self.control_step_s = self.period_s
        chosen = loaded_axes(profile, axes, pilot)
        pilots = dict(pilot or {})
        self.network = WireNetwork(self._transmit)
        self.maps = HeldMaps()
        """The held-law maps of these drives' sticks (the plant's, bounded)."""
        self._now_s = 0.0
        self._nodes = self._units
        for ax in chosen:
            cfg = config.axes[ax]
            params = dataclasses.replace(
                PlantParams.from_config(profile.axis(ax), profile.loader),
                inner_step_s=self.inner_step_s, force_limit_n=math.inf,
                slew_limit_n_per_s=math.inf)
            drive = EmulatedDrive(cfg, params, pilots.get(ax, ZERO_PILOT),
                                  rated_torque_mnm=(rated_torque_mnm or {}).get(ax))
            local: Any = LocalNode(cfg.node_id, object_dictionary(cfg.node_id))
            node = _Node(drive, local, frozenset(refuse_mapping), self.maps, self._consume)
            local.add_read_callback(lambda node=node, **kw: self._read(node, **kw))
            local.add_write_callback(lambda node=node, **kw: self._write(node, **kw))
            self.network.add_node(local)
            self._nodes[ax] = node
        self._rx_ids = frozenset(base + n.cfg.node_id for n in self._nodes.values()
                                 for base in (0x80, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700))
        self.rx_errors: Counter[str] = Counter()
        self.rx_frames = self.rx_commands = 0
        self.emcy_sent: list[tuple[Axis, int]] = []
        self._booted = False
        self._own_nodes = frozenset(n.cfg.node_id for n in self._nodes.values())
        self._by_id = {n.cfg.node_id: n for n in self._nodes.values()}
        self._heartbeats: dict[int, float] = {}
        """Node id -> when its heartbeat last came (the heartbeat consumers' evidence)."""
        for n in self._nodes.values():  # power-up: boot-up message, pre-operational
            n.local.nmt.state = "PRE-OPERATIONAL"

    # ------------------------------------------------------------------ public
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
        node.drive.fail(code, self._now_index_s() if self._index is not None else None)
        self._emcy(node, code)

    def trace_quantisers(self) -> dict[Axis, tuple[Callable[[float], float],
                                                   Callable[[float], float]]]:
        """Per axis, position and force as the drive's TPDOs carry them."""
        def pair(n: _Node) -> tuple[Callable[[float], float], Callable[[float], float]]:
            u = n.cfg.units
            return (lambda x: u.position_m(u.increments(x)),
                    lambda f: u.force_n(u.permille(f)))
        return {ax: pair(n) for ax, n in self._nodes.items()}

    # ------------------------------------------------------------------ samples
    def serve(self) -> None:
        """Answer what waits on the bus now, without a sample (SDO, NMT)."""
        t_rel = self._now_index_s()
        for _, node, frame in list(self._receive(t_rel)):
            self._act(node, frame, t_rel)

    def _boot(self) -> None:
        """Power-up, once: the boot-up message (CiA 301), pre-operational."""
        if not self._booted:
            self._booted = True
            for n in self._nodes.values():
                self._transmit(HEARTBEAT_BASE + n.cfg.node_id, bytes([Nmt.BOOT_UP]))

    # ------------------------------------------------------------------ receive
    def _receive(self, t_rel: float) -> Iterator[tuple[float, _Node, tuple[int, bytearray]]]:
        """Drain the bus: each frame acts at the sample (after the sticks have moved to
        it), in order; the unit is the node it addresses (the first for a broadcast:
        canopen dispatches it to every node itself)."""
        self._now_s = t_rel + (self._origin_s or 0.0)
        self._boot()
        first = next(iter(self._nodes.values()))
        recv = self.bus.recv
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
                continue
            self.rx_frames += 1
            can_id = frame.arbitration_id
            node = self._by_id.get(can_id & 0x7F, first)
            yield t_rel, node, (can_id, bytearray(frame.data))

    def _act(self, unit: _Node, payload: tuple[int, bytearray], t_s: float) -> None:
        can_id, data = payload
        if can_id == SYNC_COB_ID:
            self._sync(t_s)
            return
        if can_id & ~0x7F == HEARTBEAT_BASE and can_id & 0x7F not in self._own_nodes:
            self._heartbeats[can_id & 0x7F] = t_s  # a producer the consumers watch
            return
        self.rx_commands += 1
        try:
            self.network.notify(can_id, data, t_s)
        except (ValueError, struct.error, KeyError):  # a malformed frame for canopen
            self.rx_errors["malformed"] += 1
        if can_id == 0:
            self._nmt_changed()

    def _cyclic_due(self, t_rel: float) -> None:
        """The heartbeats due (canopen's NMT slave asks for them through send_periodic)."""
        self.network.due(t_rel)

    def _pending(self) -> bool:
        return False  # (a drive's frames go out as it makes them, in _send)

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

    def _consume(self, n: _Node, t_rel: float) -> None:
        """The heartbeat consumer of ``n`` (0x1016 sub 1: host id << 16 | time in ms)."""
        raw = n.consumer_raw
        limit_ms, watched = raw & 0xFFFF, (raw >> 16) & 0x7F
        last = self._heartbeats.get(watched)
        if not limit_ms or last is None:  # (monitoring starts at its first heartbeat)
            return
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
            d.command(value, self._now_index_s())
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

    def _send(self, now_s: float) -> None:
        """Nothing waits (see :meth:`_pending`)."""

    def _transmit(self, can_id: int, data: bytes) -> None:
        """One frame a drive makes (canopen's, or the boot-up and EMCY), sent at once,
        stamped with this sample's instant."""
        if self.silence is not None:
            for ax, n in self._nodes.items():
                if can_id & 0x7F == n.cfg.node_id and self.silence(self._now_s, ax, can_id):
                    return
        try:
            self.bus.send(make_frame(can_id, data, timestamp=self._now_s))
        except BusClosedError:  # the transport is gone: the run ends (exit 3), as is
            raise
        except Exception as err:  # python-can backends raise their own error types
            raise BusError(f"emulated CiA 402 drive cannot send 0x{can_id:03x}: {err}") from err
        self.tx_frames += 1
