"""The emulated moteus on a CAN FD bus: one
:class:`~loader_rt.plant.moteus_drive.EmulatedController` per ``[moteus.axes.*]`` id,
speaking the register protocol (:mod:`loader_rt.moteus.protocol`).

Clock-agnostic like the emulated ODrive (:class:`~loader_rt.plant.odrive_node.EmulatedOdrive`,
the same sample contract for ``loader-rt plant`` and ``run --sim``). A sample at ``now_s``:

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
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from loader_rt.bus import make_frame
from loader_rt.config import Profile
from loader_rt.errors import BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import moteus_config
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams
from loader_rt.plant.moteus_drive import EmulatedController
from loader_rt.plant.process import HaltHook, SampleHook

__all__ = ["EmulatedMoteus", "ReplySilence"]

ReplySilence = Callable[[float, Axis], bool]
"""``(now_s, axis) -> True``: the controller's reply at ``now_s`` is lost."""

_EPS_S = 1e-9


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


class EmulatedMoteus:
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
        self.profile, self.bus = profile, bus
        self.observer, self.halt, self.after_sample = observer, halt, after_sample
        self.silence, self.stamped = silence, stamped
        self.period_s = profile.loader.sample_period_s
        per_sample = max(1, math.ceil(self.period_s * profile.loader.inner_rate_hz - 1e-9))
        self.control_step_s = self.period_s / per_sample
        self.inner_step_s = self.control_step_s
        chosen = tuple(axes) if axes else tuple(a.axis for a in profile.axes)
        pilots = dict(pilot or {})
        for ax in pilots:
            if ax not in chosen:
                raise ConfigError(f"pilot input given for axis {ax.label!r}, which is not loaded")
        self._ctrl: dict[Axis, EmulatedController] = {}
        for ax in chosen:
            params = dataclasses.replace(
                PlantParams.from_config(profile.axis(ax), profile.loader),
                inner_step_s=self.control_step_s, ideal_continuous=False,
                force_limit_n=math.inf, slew_limit_n_per_s=math.inf)
            self._ctrl[ax] = EmulatedController(config.axes[ax], params,
                                                pilots.get(ax, ZERO_PILOT))
        self._by_addr = {(c.mo.can_prefix, c.mo.id): c for c in self._ctrl.values()}
        self._rx_ids = frozenset(p.arbitration_id(c.mo.id, config.source_id,
                                                  prefix=c.mo.can_prefix, reply=False)
                                 for c in self._ctrl.values())
        self._due: deque[tuple[float, EmulatedController, p.Parsed, int, bool]] = deque()
        self._out: list[tuple[EmulatedController, int, bytes]] = []
        self._origin_s = time_origin_s
        self._index: int | None = None
        self.rx_errors: Counter[str] = Counter()
        self.rx_frames = self.rx_commands = self.tx_frames = 0
        self.samples = 0
        self.last_sample_s: float | None = None

    # ------------------------------------------------------------------ public
    @property
    def axes(self) -> tuple[Axis, ...]:
        return tuple(self._ctrl)

    @property
    def rx_ids(self) -> frozenset[int]:
        """Every id a controller here sends on (the log marks them received by the host)."""
        return self._rx_ids

    def controller(self, axis: Axis) -> EmulatedController:
        """The emulated controller of ``axis`` (its state, for tests and views)."""
        try:
            return self._ctrl[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this emulated moteus") \
                from None

    def set_pilot(self, axis: Axis, pilot: PilotForce) -> None:
        self.controller(axis).pilot = pilot

    def fail(self, axis: Axis, code: int) -> None:
        """Fault ``code`` (register 0x00f, e.g. 33 motor driver fault) on ``axis`` now."""
        self.controller(axis).fail(code)

    def plant_time(self, now_s: float) -> float:
        return now_s - (self._origin_s if self._origin_s is not None else now_s)

    def trace_quantisers(self) -> dict[Axis, tuple[Callable[[float], float],
                                                   Callable[[float], float]]]:
        """Per axis, position and force as the replies carry them (float32)."""
        def pair(c: EmulatedController) -> tuple[Callable[[float], float],
                                                 Callable[[float], float]]:
            sc = c.scale
            return (lambda x: sc.metres(_f32(sc.turns(x))),
                    lambda f: sc.force(_f32(sc.torque(f))))
        return {ax: pair(c) for ax, c in self._ctrl.items()}

    # ------------------------------------------------------------------ samples
    def sample(self, now_s: float) -> None:
        """One sample at ``now_s`` (module docstring)."""
        self._sample(now_s, None)

    def run_samples(self, times_s: Sequence[float], *,
                    before_send: Callable[[float], None] | None = None,
                    after_send: Callable[[float], None] | None = None) -> None:
        """:meth:`sample` at each of ``times_s`` (the simulated world's batch)."""
        for t in times_s:
            sent = self.tx_frames
            self._sample(t, before_send)
            if after_send is not None and self.tx_frames != sent:
                after_send(t)

    def _sample(self, now_s: float, before_send: Callable[[float], None] | None) -> None:
        if self.halt is not None and self.halt(now_s):
            self.last_sample_s = now_s
            return
        if self._origin_s is None:
            self._origin_s = now_s
        t_rel = now_s - self._origin_s
        self._receive(t_rel)
        h = self.control_step_s
        if self._index is None:
            self._index = round(t_rel / h)
        idx0, idx1 = self._index, max(self._index, round(t_rel / h))
        ctrls = self._ctrl.values()
        for i in range(idx0, idx1):
            t0 = i * h
            self._apply(t0)
            for c in ctrls:
                c.control_period(t0, t0 + h)
        self._index = idx1
        t_now = idx1 * h
        self._apply(t_now, all_due=not self.stamped)
        for c in ctrls:
            c.check(t_now)
        if self._out:
            if before_send is not None:
                before_send(now_s)
            self._send(now_s)
        if self.observer is not None:
            for ax, c in self._ctrl.items():
                self.observer(ax, now_s, c.stick.position_m, c.force_n())
        self.samples += 1
        self.last_sample_s = now_s
        if self.after_sample is not None:
            self.after_sample(now_s)

    # ------------------------------------------------------------------ receive
    def _receive(self, t_rel: float) -> None:
        recv, origin = self.bus.recv, self._origin_s
        assert origin is not None
        got: list[tuple[float, EmulatedController, p.Parsed, int, bool]] = []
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
            at = t_rel
            if self.stamped and frame.timestamp > 0.0:
                at = min(t_rel, frame.timestamp - origin)
            self.rx_commands += 1
            got.append((at, c, parsed, addr.source, addr.reply))
        got.sort(key=lambda item: item[0])  # (stable: arrival order within a stamp)
        self._due.extend(got)

    def _apply(self, t_s: float, *, all_due: bool = False) -> None:
        """The frames due at the control instant ``t_s`` (arrived at or before it; with
        ``all_due`` every frame received)."""
        due = self._due
        while due and (all_due or due[0][0] <= t_s + _EPS_S):
            _, c, parsed, source, reply = due.popleft()
            values = c.handle(parsed, t_s)
            if reply and values:
                self._out.append((c, source, p.reply_frame(values)))

    # ------------------------------------------------------------------ send
    def _send(self, now_s: float) -> None:
        out, self._out = self._out, []
        for c, source, data in out:
            if self.silence is not None and self.silence(now_s, c.mo.axis):
                continue
            arb_id = p.arbitration_id(c.mo.id, source, prefix=c.mo.can_prefix, reply=False)
            try:
                self.bus.send(make_frame(arb_id, data, timestamp=now_s, fd=True, extended=True))
            except Exception as err:  # python-can backends raise their own error types
                raise BusError(f"emulated moteus cannot send 0x{arb_id:x}: {err}") from err
            self.tx_frames += 1
