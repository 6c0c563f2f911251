"""The emulated moteus on a CAN FD bus: one
:class:`~loader_rt.plant.moteus_drive.EmulatedController` per ``[moteus.axes.*]`` id,
speaking the register protocol (:mod:`loader_rt.moteus.protocol`).

Clock-agnostic like the emulated ODrive, on the same sample loop
(:class:`~loader_rt.plant.drive_node.DriveNode`: ``loader-rt plant`` and ``run --sim``).
A sample at ``now_s``:

1. drain every pending frame; an extended CAN FD frame addressed to one of our ids
   (``prefix << 16 | [0x8000] | source << 8 | id``) is parsed; with ``stamped`` (the
   simulated world) it acts from the first control period at or after its stamp, else
   from ``now_s``;
2. run the control periods since the last sample (``loader.inner_rate_hz``, a whole
   number per sample): each applies the frames due, then
   :meth:`EmulatedController.control_period`;
3. send the replies (frames with the reply bit and a query), on
   ``prefix << 16 | id << 8 | source``, CAN FD with bit-rate switch, stamped ``now_s``.

A frame that is not FD, or not extended, is not a moteus frame (counted, ignored); a
malformed one is counted. Fault hooks, as the other loaders': ``halt`` (the controller
stopped: no sample), ``silence`` (drop one reply), ``after_sample``, and
:meth:`EmulatedMoteus.fail` (a fault code).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from loader_rt.bus import make_frame
from loader_rt.config import Profile
from loader_rt.errors import BusClosedError, BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import moteus_config
from loader_rt.plant.drive_node import DriveNode, loaded_axes
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams
from loader_rt.plant.moteus_drive import EmulatedController
from loader_rt.plant.process import HaltHook, SampleHook

__all__ = ["EmulatedMoteus", "ReplySilence"]

ReplySilence = Callable[[float, Axis], bool]
"""``(now_s, axis) -> True``: the controller's reply at ``now_s`` is lost."""


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


class EmulatedMoteus(DriveNode[EmulatedController]):
    """moteus controllers on ``bus``, one per axis of ``profile`` (module docstring).

    Parameters
    ----------
    profile
        A profile with ``[loader] protocol = "moteus"`` (its ``[moteus]`` is validated).
    bus
        An open python-can bus (CAN FD).
    pilot, axes, time_origin_s, observer, halt, after_sample, stamped
        As for :class:`~loader_rt.plant.odrive_node.EmulatedOdrive`.
    silence
        Drop replies (:data:`ReplySilence`).
    """

    def __init__(self, profile: Profile, bus: Any, *,
                 pilot: Mapping[Axis, PilotForce] | None = None,
                 axes: Sequence[Axis] | None = None, time_origin_s: float | None = None,
                 observer: Callable[[Axis, float, float, float], None] | None = None,
                 halt: HaltHook | None = None, after_sample: SampleHook | None = None,
                 stamped: bool = False, silence: ReplySilence | None = None) -> None:
        config = moteus_config(profile)
        super().__init__(profile, bus, time_origin_s=time_origin_s, observer=observer,
                         halt=halt, after_sample=after_sample, stamped=stamped)
        self.silence = silence
        pilots = dict(pilot or {})
        for ax in loaded_axes(profile, axes, pilots):
            params = dataclasses.replace(
                PlantParams.from_config(profile.axis(ax), profile.loader),
                inner_step_s=self.control_step_s, ideal_continuous=False,
                force_limit_n=math.inf, slew_limit_n_per_s=math.inf)
            self._units[ax] = EmulatedController(config.axes[ax], params,
                                                 pilots.get(ax, ZERO_PILOT))
        self._by_addr = {(c.mo.can_prefix, c.mo.id): c for c in self._units.values()}
        self._rx_ids = frozenset(p.arbitration_id(c.mo.id, config.source_id,
                                                  prefix=c.mo.can_prefix, reply=False)
                                 for c in self._units.values())
        self._out: list[tuple[EmulatedController, int, bytes]] = []
        self.rx_errors: Counter[str] = Counter()
        self.rx_frames = self.rx_commands = 0

    # ------------------------------------------------------------------ public
    @property
    def rx_ids(self) -> frozenset[int]:
        """Every id a controller here sends on (the log marks them received by the host)."""
        return self._rx_ids

    def controller(self, axis: Axis) -> EmulatedController:
        """The emulated controller of ``axis`` (its state, for tests and views)."""
        try:
            return self._units[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this emulated moteus") \
                from None

    def set_pilot(self, axis: Axis, pilot: PilotForce) -> None:
        self.controller(axis).pilot = pilot

    def fail(self, axis: Axis, code: int) -> None:
        """Fault ``code`` (register 0x00f, e.g. 33 motor driver fault) on ``axis`` now."""
        self.controller(axis).fail(code)

    def trace_quantisers(self) -> dict[Axis, tuple[Callable[[float], float],
                                                   Callable[[float], float]]]:
        """Per axis, position and force as the replies carry them (float32)."""
        def pair(c: EmulatedController) -> tuple[Callable[[float], float],
                                                 Callable[[float], float]]:
            sc = c.scale
            return (lambda x: sc.metres(_f32(sc.turns(x))),
                    lambda f: sc.force(_f32(sc.torque(f))))
        return {ax: pair(c) for ax, c in self._units.items()}

    # ------------------------------------------------------------------ the protocol
    def _receive(self, t_rel: float) -> Iterator[tuple[float, EmulatedController, Any]]:
        recv = self.bus.recv
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or not frame.is_extended_id:
                continue
            addr = p.split_id(frame.arbitration_id)
            c = self._by_addr.get((addr.prefix, addr.dest))
            if c is None:
                continue  # another device's, or a reply to a host
            self.rx_frames += 1
            if not frame.is_fd:
                self.rx_errors["not_fd"] += 1
                continue
            try:
                parsed = p.parse(bytes(frame.data))
            except ValueError:
                self.rx_errors["malformed"] += 1
                continue
            self.rx_commands += 1
            yield self._arrival(t_rel, frame.timestamp), c, (parsed, addr.source, addr.reply)

    def _act(self, unit: EmulatedController, payload: Any, t_s: float) -> None:
        parsed, source, reply = payload
        values = unit.handle(parsed, t_s)
        if reply and values:
            self._out.append((unit, source, p.reply_frame(values)))

    def _pending(self) -> bool:
        return bool(self._out)

    def _send(self, now_s: float) -> None:
        out, self._out = self._out, []
        for c, source, data in out:
            if self.silence is not None and self.silence(now_s, c.mo.axis):
                continue
            arb_id = p.arbitration_id(c.mo.id, source, prefix=c.mo.can_prefix, reply=False)
            try:
                self.bus.send(make_frame(arb_id, data, timestamp=now_s, fd=True, extended=True))
            except BusClosedError:  # the transport is gone: the run ends (exit 3), as is
                raise
            except Exception as err:  # python-can backends raise their own error types
                raise BusError(f"emulated moteus cannot send 0x{arb_id:x}: {err}") from err
            self.tx_frames += 1
