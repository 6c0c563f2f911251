"""The emulated ODrive on a CAN bus: one :class:`~loader_rt.plant.odrive_drive.EmulatedAxis`
per ``[odrive.axes.*]`` node, speaking CANSimple (:mod:`loader_rt.odrive.protocol`).

Clock-agnostic like :class:`~loader_rt.plant.node.VirtualLoader`: :meth:`EmulatedOdrive.sample`
is one sample at a time the caller gives (monotonic seconds from ``loader-rt plant``, or
the simulated clock of ``run --sim``, :class:`~loader_rt.runtime.sim.SimWorld`); frames
are drained with ``bus.recv(timeout=0)``. A sample at ``now_s``:

1. drain every pending frame; a host frame for one of our nodes is decoded in that
   node's firmware layout (an RTR asks for a drive message); with ``stamped`` (the
   simulated world, where frames carry the caller's clock) a frame acts from the first
   control period at or after its stamp, as a drive handling CAN between two control
   periods does; otherwise from ``now_s``;
2. run the control periods since the last sample (``loader.inner_rate_hz``, a whole
   number per sample): each applies the frames due, checks, computes the torque from
   the state and holds it over the period (:meth:`EmulatedAxis.control_period`);
3. answer the RTRs and SDO reads, then the cyclic messages whose period starts at this
   sample (``heartbeat_msg_rate_ms``, ``encoder_msg_rate_ms``, ``torque_msg_rate_ms``,
   counted from the time origin), stamped ``now_s``.

Fault hooks, as the virtual loader's: ``halt`` (the drive process stopped: no sample),
``silence`` (drop one outgoing message: a lost heartbeat or estimate), ``after_sample``,
and :meth:`EmulatedOdrive.fail` (an error raised in the drive, e.g. DRV_FAULT).
:func:`emulated_loader` is the factory the daemon and the CLI call: the loader a
profile's protocol names.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, NamedTuple

from loader_rt.bus import make_frame
from loader_rt.config import Profile
from loader_rt.errors import BusClosedError, BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import odrive_config
from loader_rt.plant.cia402_node import EmulatedCia402
from loader_rt.plant.drive_node import DriveNode, loaded_axes
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams
from loader_rt.plant.moteus_node import EmulatedMoteus
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.odrive_drive import VERSION, DriveWatchdog, EmulatedAxis
from loader_rt.plant.process import HaltHook, SampleHook

__all__ = ["EmulatedOdrive", "SilenceHook", "emulated_loader"]

SilenceHook = Callable[[float, Axis, p.Cmd], bool]
"""``(now_s, axis, cmd) -> True``: the drive's frame ``cmd`` at ``now_s`` is lost."""

_CYCLIC_ORDER = (p.Cmd.HEARTBEAT, p.Cmd.GET_ENCODER_ESTIMATES, p.Cmd.GET_TORQUES)


class _Rtr(NamedTuple):
    """A remote frame asking for the drive's message ``cmd``."""

    cmd: int


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


class EmulatedOdrive(DriveNode[EmulatedAxis]):
    """ODrives on ``bus``, one per axis of ``profile`` (module docstring).

    Parameters
    ----------
    profile
        A profile with ``[loader] protocol = "odrive"`` (its ``[odrive]`` is validated).
    bus
        An open python-can bus.
    pilot, axes, time_origin_s, observer, halt, after_sample
        As for :class:`~loader_rt.plant.node.VirtualLoader`.
    stamped
        Frames act from their stamp (the caller's clock: the simulated world).
    silence
        Drop outgoing frames (:data:`SilenceHook`).
    watchdog
        Per axis, the drive's own watchdog when it differs from what the profile declares
        (a drive configured wrong over USB).
    """

    def __init__(self, profile: Profile, bus: Any, *,
                 pilot: Mapping[Axis, PilotForce] | None = None,
                 axes: Sequence[Axis] | None = None, time_origin_s: float | None = None,
                 observer: Callable[[Axis, float, float, float], None] | None = None,
                 halt: HaltHook | None = None, after_sample: SampleHook | None = None,
                 stamped: bool = False, silence: SilenceHook | None = None,
                 watchdog: Mapping[Axis, DriveWatchdog] | None = None) -> None:
        config = odrive_config(profile)
        super().__init__(profile, bus, time_origin_s=time_origin_s, observer=observer,
                         halt=halt, after_sample=after_sample, stamped=stamped)
        self.silence = silence
        pilots = dict(pilot or {})
        self._drives = self._units
        for ax in loaded_axes(profile, axes, pilots):
            od = config.axes[ax]
            params = dataclasses.replace(
                PlantParams.from_config(profile.axis(ax), profile.loader),
                inner_step_s=self.control_step_s, ideal_continuous=False,
                force_limit_n=math.inf, slew_limit_n_per_s=math.inf,
                # the drive's vel_gain renders the loader's damping: not the stick's too
                hardware_damping_n_s_per_m=0.0 if od.drive_damping
                else profile.axis(ax).hardware_damping_n_s_per_m)
            self._drives[ax] = EmulatedAxis(od, params, pilots.get(ax, ZERO_PILOT),
                                            watchdog=(watchdog or {}).get(ax))
        self._by_node = {d.od.node_id: d for d in self._drives.values()}
        self._rx_ids = frozenset(p.arbitration_id(d.od.node_id, lay.cmd)
                                 for d in self._drives.values()
                                 for lay in p.LAYOUTS[d.fw].values() if lay.from_drive)
        self._cyclic = [(d, cmd, ms * 1e-3) for d in self._drives.values()
                        for cmd, ms in zip(_CYCLIC_ORDER, (d.od.heartbeat_msg_rate_ms,
                                                           d.od.encoder_msg_rate_ms,
                                                           d.od.torque_msg_rate_ms), strict=True)
                        if ms > 0 and p.has(d.fw, _reply_type(cmd))]
        self._slots: dict[tuple[int, p.Cmd], int] = {}
        self._out: list[tuple[EmulatedAxis, Any]] = []
        self.rx_errors: Counter[str] = Counter()
        self.rx_frames = self.rx_commands = self.send_failures = 0

    # ------------------------------------------------------------------ public
    @property
    def rx_ids(self) -> frozenset[int]:
        """Every id a drive here sends (the log marks them received by the host)."""
        return self._rx_ids

    def drive(self, axis: Axis) -> EmulatedAxis:
        """The emulated drive of ``axis`` (its state, for tests and views)."""
        try:
            return self._drives[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this emulated ODrive") from None

    def set_pilot(self, axis: Axis, pilot: PilotForce) -> None:
        self.drive(axis).pilot = pilot

    def fail(self, axis: Axis, bits: int) -> None:
        """Raise the drive's axis error ``bits`` (a DRV_FAULT, an over-temperature ...)
        now (at the last sample)."""
        self.drive(axis).fail(bits, self._now_index_s())

    def trace_quantisers(self) -> dict[Axis, tuple[Callable[[float], float],
                                                   Callable[[float], float]]]:
        """Per axis, position and force as the drive's float32 frames carry them."""
        def pair(d: EmulatedAxis) -> tuple[Callable[[float], float], Callable[[float], float]]:
            sc = d.scale
            return (lambda x: sc.metres(_f32(sc.turns(x))),
                    lambda f: sc.force(_f32(sc.torque(f))))
        return {ax: pair(d) for ax, d in self._drives.items()}

    # ------------------------------------------------------------------ the protocol
    def _receive(self, t_rel: float) -> Iterator[tuple[float, EmulatedAxis, Any]]:
        recv = self.bus.recv
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_extended_id:
                continue
            node, cmd = p.split_id(frame.arbitration_id)
            d = self._by_node.get(node)
            if d is None:
                continue  # another device
            self.rx_frames += 1
            at = self._arrival(t_rel, frame.timestamp)
            if frame.is_remote_frame:
                yield at, d, _Rtr(cmd)
                continue
            lay = p.layout(d.fw, cmd)
            if lay is None or lay.from_drive:
                self.rx_errors["not_a_host_command" if lay is not None else "unknown"] += 1
                continue
            try:
                msg = p.decode(d.fw, cmd, bytes(frame.data))
            except ValueError:
                self.rx_errors["malformed"] += 1
                continue
            self.rx_commands += 1
            yield at, d, msg

    def _act(self, unit: EmulatedAxis, payload: Any, t_s: float) -> None:
        if isinstance(payload, _Rtr):
            self._answer(unit, payload.cmd)
            return
        reply = unit.handle(payload, t_s)
        if reply is not None:
            self._out.append((unit, reply))

    def _pending(self) -> bool:
        return bool(self._out)

    def _answer(self, d: EmulatedAxis, cmd: int) -> None:
        """An RTR for one of the drive's messages."""
        if cmd == p.Cmd.GET_VERSION:
            if d.fw is p.Firmware.V0_6:
                self._out.append((d, VERSION))
            return
        if cmd == p.Cmd.ESTOP:
            d.estop()
            return
        msg = _reply(d, cmd)
        if msg is not None and p.has(d.fw, type(msg)):
            self._out.append((d, msg))

    # ------------------------------------------------------------------ send
    def _cyclic_due(self, t_rel: float) -> None:
        for d, cmd, period in self._cyclic:
            key = (d.od.node_id, cmd)
            slot = math.floor(t_rel / period + 1e-6)  # (a sample late by rounding: same slot)
            if self._slots.get(key) != slot:
                self._slots[key] = slot
                msg = _reply(d, cmd)
                if msg is not None:
                    self._out.append((d, msg))

    def _send(self, now_s: float) -> None:
        out, self._out = self._out, []
        for d, msg in out:
            cmd = p.split_id(p.encode(d.fw, 0, msg)[0])[1]
            if self.silence is not None and self.silence(now_s, d.od.axis, p.Cmd(cmd)):
                continue
            arb_id, data = p.encode(d.fw, d.od.node_id, msg)
            try:
                self.bus.send(make_frame(arb_id, data, timestamp=now_s))
            except BusClosedError:  # the transport is gone: the run ends (exit 3), as is
                raise
            except Exception as err:  # python-can backends raise their own error types
                raise BusError(f"emulated ODrive cannot send 0x{arb_id:03x}: {err}") from err
            self.tx_frames += 1


def _reply_type(cmd: p.Cmd) -> type[Any]:
    return {p.Cmd.HEARTBEAT: p.Heartbeat, p.Cmd.GET_ENCODER_ESTIMATES: p.EncoderEstimates,
            p.Cmd.GET_TORQUES: p.Torques, p.Cmd.GET_ERROR: p.GetError}.get(cmd, type(None))


def _reply(d: EmulatedAxis, cmd: int) -> Any | None:
    if cmd == p.Cmd.HEARTBEAT:
        return d.heartbeat()
    if cmd == p.Cmd.GET_ENCODER_ESTIMATES:
        return d.estimates()
    if cmd == p.Cmd.GET_TORQUES:
        return d.torques()
    if cmd == p.Cmd.GET_ERROR:
        return d.error_status()
    return None


def emulated_loader(profile: Profile, bus: Any, *, pilot: Mapping[Axis, PilotForce] | None = None,
                    axes: Sequence[Axis] | None = None, stamped: bool = False
                    ) -> VirtualLoader | EmulatedOdrive | EmulatedMoteus | EmulatedCia402:
    """The loader ``profile``'s protocol names, on ``bus``: the project DBC's
    :class:`VirtualLoader`, the emulated ODrive or moteus (``stamped``: frames act from
    their stamp, the simulated world's clock) or the emulated CiA 402 drives (frames act
    at the sample that reads them: the SYNC falls on a sample)."""
    if profile.loader.protocol == "cia402":
        return EmulatedCia402(profile, bus, pilot=pilot, axes=axes)
    if profile.loader.protocol == "odrive":
        return EmulatedOdrive(profile, bus, pilot=pilot, axes=axes, stamped=stamped)
    if profile.loader.protocol == "moteus":
        return EmulatedMoteus(profile, bus, pilot=pilot, axes=axes, stamped=stamped)
    return VirtualLoader(profile, bus, pilot=pilot, axes=axes)
