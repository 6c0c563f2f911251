"""The sample loop every emulated drive shares (the ODrive's, the moteus's, the CiA 402
drives'), written once.

A drive node is a set of units (one emulated drive per axis, each with its stick)
behind one bus. :meth:`DriveNode.sample` at ``now_s``:

1. the protocol's :meth:`DriveNode._receive` queues the frames that arrived, each as
   ``(at_s, unit, payload)`` (``at_s`` its stamp with ``stamped``, else the sample);
2. the control periods since the last sample run, a whole number per sample: each
   first acts on the frames due (:meth:`DriveNode._act`), then checks the units and
   advances their sticks (``unit.control_period``);
3. the frames due at the sample instant (every frame received without ``stamped``),
   the units' checks, the protocol's cyclic messages (:meth:`DriveNode._cyclic_due`),
   then everything queued for the bus goes out (:meth:`DriveNode._send`), stamped
   ``now_s``; the observer sees every axis.

Pure of any protocol: the subclasses (:class:`~loader_rt.plant.odrive_node.EmulatedOdrive`,
:class:`~loader_rt.plant.moteus_node.EmulatedMoteus`,
:class:`~loader_rt.plant.cia402_node.EmulatedCia402`) parse and build frames.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Generic, Protocol, TypeVar

from loader_rt.config import Profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis
from loader_rt.plant.dynamics import PilotForce, PlantState
from loader_rt.plant.process import HaltHook, SampleHook

__all__ = ["DriveNode", "DriveUnit", "control_step_s", "loaded_axes"]

_EPS_S = 1e-9


class DriveUnit(Protocol):
    """One emulated drive with its stick, as the sample loop drives it."""

    @property
    def stick(self) -> PlantState: ...

    def control_period(self, t0_s: float, t1_s: float) -> None: ...

    def check(self, t_s: float) -> None: ...

    def force_n(self) -> float: ...


U = TypeVar("U", bound=DriveUnit)


def control_step_s(profile: Profile) -> float:
    """The control period: ``loader.inner_rate_hz`` rounded up to a whole number of
    periods per loader sample."""
    period = profile.loader.sample_period_s
    return period / max(1, math.ceil(period * profile.loader.inner_rate_hz - 1e-9))


def loaded_axes(profile: Profile, axes: Sequence[Axis] | None,
                pilot: Mapping[Axis, PilotForce] | None) -> tuple[Axis, ...]:
    """The axes a node loads (default: the profile's); ``ConfigError`` for a pilot input
    on an axis that is not loaded."""
    chosen = tuple(axes) if axes else tuple(a.axis for a in profile.axes)
    for ax in pilot or {}:
        if ax not in chosen:
            raise ConfigError(f"pilot input given for axis {ax.label!r}, which is not loaded")
    return chosen


class DriveNode(Generic[U]):
    """The shared sample loop (module docstring); a subclass fills ``_units`` and
    implements :meth:`_receive`, :meth:`_act` and :meth:`_send`."""

    def __init__(self, profile: Profile, bus: Any, *, time_origin_s: float | None,
                 observer: Callable[[Axis, float, float, float], None] | None,
                 halt: HaltHook | None, after_sample: SampleHook | None,
                 stamped: bool) -> None:
        self.profile, self.bus = profile, bus
        self.observer, self.halt, self.after_sample = observer, halt, after_sample
        self.stamped = stamped
        self.period_s = profile.loader.sample_period_s
        self.control_step_s = control_step_s(profile)
        self.inner_step_s = self.control_step_s  # (the name VirtualLoader's callers read)
        self._units: dict[Axis, U] = {}
        self._due: deque[tuple[float, U, Any]] = deque()
        self._origin_s = time_origin_s
        self._index: int | None = None
        self.tx_frames = 0
        self.samples = 0
        self.last_sample_s: float | None = None

    @property
    def axes(self) -> tuple[Axis, ...]:
        return tuple(self._units)

    def plant_time(self, now_s: float) -> float:
        return now_s - (self._origin_s if self._origin_s is not None else now_s)

    def _now_index_s(self) -> float:
        """The control instant of the last sample (0 before the first)."""
        return self._index * self.control_step_s if self._index is not None else 0.0

    # ------------------------------------------------------------------ samples
    def sample(self, now_s: float) -> None:
        """One sample at ``now_s`` (module docstring)."""
        self._sample(now_s, None)

    def run_samples(self, times_s: Sequence[float], *,
                    before_send: Callable[[float], None] | None = None,
                    after_send: Callable[[float], None] | None = None) -> None:
        """:meth:`sample` at each of ``times_s``; ``before_send`` before a sample's frames
        go out, ``after_send`` after a sample that sent some (the simulated world)."""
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
        self._due.extend(sorted(self._receive(t_rel), key=lambda item: item[0]))  # (stable)
        h = self.control_step_s
        if self._index is None:
            self._index = round(t_rel / h)
        idx0, idx1 = self._index, max(self._index, round(t_rel / h))
        units = self._units.values()
        for i in range(idx0, idx1):
            t0 = i * h
            self._apply(t0)
            for u in units:
                u.control_period(t0, t0 + h)
        self._index = idx1
        t_now = idx1 * h
        self._apply(t_now, all_due=not self.stamped)
        for u in units:
            u.check(t_now)
        self._cyclic_due(t_rel)
        if self._pending():
            if before_send is not None:
                before_send(now_s)
            self._send(now_s)
        if self.observer is not None:
            for ax, u in self._units.items():
                self.observer(ax, now_s, u.stick.position_m, u.force_n())
        self.samples += 1
        self.last_sample_s = now_s
        if self.after_sample is not None:
            self.after_sample(now_s)

    def _arrival(self, t_rel: float, stamp: float) -> float:
        """When a frame received at the sample ``t_rel`` acts: from its stamp (``stamped``,
        the simulated world's clock), else from the sample."""
        origin = self._origin_s
        if self.stamped and stamp > 0.0 and origin is not None:
            return min(t_rel, stamp - origin)
        return t_rel

    def _apply(self, t_s: float, *, all_due: bool = False) -> None:
        """The frames due at the control instant ``t_s`` (arrived at or before it; with
        ``all_due`` every frame received)."""
        due = self._due
        while due and (all_due or due[0][0] <= t_s + _EPS_S):
            _, unit, payload = due.popleft()
            self._act(unit, payload, t_s)

    # ------------------------------------------------------------------ the protocol's
    def _receive(self, t_rel: float) -> Iterable[tuple[float, U, Any]]:
        """Drain the bus: ``(at_s, unit, payload)`` per frame for a unit here."""
        raise NotImplementedError

    def _act(self, unit: U, payload: Any, t_s: float) -> None:
        """One received frame's effect at the control instant ``t_s``."""
        raise NotImplementedError

    def _cyclic_due(self, t_rel: float) -> None:
        """Queue the messages a unit sends by itself at this sample (none by default)."""

    def _pending(self) -> bool:
        """Frames queued to send."""
        raise NotImplementedError

    def _send(self, now_s: float) -> None:
        """Send the queued frames, stamped ``now_s``."""
        raise NotImplementedError
