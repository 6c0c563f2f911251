"""The virtual loader on a CAN bus: answers the feel computer as the hardware would.

Clock-agnostic: :meth:`VirtualLoader.sample` is one loader sample at a time the
caller gives (real monotonic seconds from ``loader-rt plant``, or a simulated
clock in a single-thread lockstep with the feel-computer daemon). No threads, no
python-can Notifier: frames are drained with ``bus.recv(timeout=0)``.

Timing of a sample at ``now_s``:

1. drain and decode every pending frame (arrival time = ``now_s``); frame errors are
   counted in ``rx_errors[kind]`` and E2E failures feed the axis watchdog;
2. integrate every axis over ``[previous sample, now_s)`` with the law in force there;
3. apply the commands that are due (arrival + ``transport_delay_s`` <= ``now_s``): they
   act from ``now_s`` on. So in the lockstep, a command sent at exactly ``t`` before
   ``sample(t)`` acts from ``t`` and one sent between samples acts from the next sample
   (the DAC's zero-order hold);
4. run the watchdog, then, on a reporting sample, send one ``LoaderState`` per axis
   stamped ``now_s`` (sensor quantisation = the DBC resolution, applied by the codec's
   encode). The loader reports every ``k``-th sample, ``k = state period / sample
   period`` (``loader.state_period_s``, default one state per feel-computer frame
   ``T``: :func:`loader_rt.config.state_samples`), on the samples whose index since
   the time origin is a multiple of ``k`` (or the first sample after it, if a real-time
   loader skipped that one): in the lockstep those are the frame instants
   ``nT`` (or every ``S / T``-th of them), so the feel computer reads exactly the state
   it read when every sample was sent, and the bus carries only what it consumes.
   An optional ``observer`` sees every sample of every axis (the simulated world's
   loader-rate traces), reported or not.

The plant integrates on its own inner-loop grid: a whole number of inner steps per
sample period (``ceil(sample_period_s * inner_rate_hz)``, so the inner rate is at least
the configured one and every sample instant is on the grid). The time since the first
sample is rounded to that grid, as a real loader's servo clock would: in a lockstep the
samples land exactly on it; in real time the plant lags ``now_s`` by under half an
inner step. Pilot inputs run on the same time base: seconds since ``time_origin_s``
(default: the first sample).

One sample path and one fast path. Every sample runs :meth:`VirtualLoader._sample`,
which calls each axis through :class:`~loader_rt.plant.axis.AxisPlant`'s small
interface (advance, command, finish) and the bus through
:class:`~loader_rt.plant.port.DbcPort` (the project DBC, in one place). The fast
path, :meth:`VirtualLoader.run_samples`, takes a sample whose bus holds nothing, with
no command due and no watchdog running out, while every axis stays in its
:class:`~loader_rt.plant.held.HeldSegment` (a settled law, a flat pilot force, inside
the travel and the force limit): the same functions as the sample path, minus the
receive and the per-sample tests that cannot fail there (the simulated world between
two frames). ``lean=False`` turns both the held segments and the fast path off: the
reference ``tests/test_plant_batch.py`` compares them with, bit for bit. The loader
owns its held-law maps (:class:`~loader_rt.plant.held.HeldMaps`); a map is built on
a law's first sample and is a function of its key, so a run gives the same bits
whatever ran before it in the process. Fault injection uses hooks
(``report``, ``halt``, ``after_sample``), never method replacement.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from loader_rt.codec import Codec
from loader_rt.config import Profile, state_samples
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis
from loader_rt.plant.axis import AxisPlant, AxisReport
from loader_rt.plant.drive_node import loaded_axes
from loader_rt.plant.dynamics import ZERO_PILOT, PilotForce, PlantParams
from loader_rt.plant.held import HeldMaps
from loader_rt.plant.port import E2E_KINDS, RX_ERROR_KINDS, DbcPort, Verdict, loader_e2e
from loader_rt.plant.process import HaltHook, SampleHook
from loader_rt.plant.sensor import ReportHook
from loader_rt.plant.supervisor import AxisSupervisor, Command

__all__ = ["E2E_KINDS", "RX_ERROR_KINDS", "AxisReport", "SampleObserver", "VirtualLoader",
           "loader_e2e"]

SampleObserver = Callable[[Axis, float, float, float], None]
"""``(axis, now_s, position_m, force_n)`` of every sample (unquantised plant values)."""


def _port_counter(name: str) -> Any:
    """A read-only view of the port's counter ``name`` (:class:`DbcPort`)."""
    return property(lambda self: getattr(self.port, name), doc=f":attr:`DbcPort.{name}`")


class VirtualLoader:
    """A control loader on ``bus`` (see the module docstring for the sample timing).

    Parameters
    ----------
    profile
        Axis hardware (``AxisConfig``) and loader settings (``LoaderConfig``).
    bus
        An open python-can bus (from :func:`loader_rt.bus.open_bus`).
    pilot
        Pilot force per axis (default: none). Change later with :meth:`set_pilot`.
    codec
        The loader's codec (its own alive counters); default a new :class:`Codec`.
    axes
        Axes to load (default: every axis of the profile).
    time_origin_s
        ``now_s`` that is time 0 of the plant and the pilot inputs (default: the first
        sample's ``now_s``).
    state_every
        Report every this many samples (default :func:`loader_rt.config.state_samples`
        of the profile: one state per ``loader.state_period_s``, or per frame ``T``).
    observer
        Called with every sample of every axis (see :data:`SampleObserver`).
    lean
        Held segments and the fast path (default); ``False``: the general code only,
        the reference they are tested against.
    report
        A sensor fault: maps ``(axis, t_s, (x, v, F))`` to what a state reports, ``t_s``
        the plant's time (seconds since the time origin, as the pilot inputs'); the
        stick is untouched (``loader_rt.plant.sensor``). Default: the truth.
    halt
        A process fault: ``now_s -> True`` while the loader process is stopped
        (``loader_rt.plant.process``); such a sample does not happen.
    after_sample
        Called with ``now_s`` after every sample (a test's or the campaign's recorder).
    """

    def __init__(
        self,
        profile: Profile,
        bus: Any,
        *,
        pilot: Mapping[Axis, PilotForce] | None = None,
        codec: Codec | None = None,
        axes: Sequence[Axis] | None = None,
        time_origin_s: float | None = None,
        state_every: int | None = None,
        observer: SampleObserver | None = None,
        lean: bool = True,
        report: ReportHook | None = None,
        halt: HaltHook | None = None,
        after_sample: SampleHook | None = None,
    ) -> None:
        self.profile = profile
        self.report, self.halt, self.after_sample = report, halt, after_sample
        self.lean = lean
        self.state_every = state_every if state_every is not None else state_samples(profile)
        if self.state_every < 1:
            raise ConfigError(f"state_every must be >= 1, got {self.state_every!r}")
        self.observer = observer
        self.period_s = profile.loader.sample_period_s
        # A whole number of inner steps per sample (at least inner_rate_hz), so that the
        # inner grid contains every sample instant and commands act exactly at a sample.
        per_sample = max(1, math.ceil(self.period_s * profile.loader.inner_rate_hz - 1e-9))
        self.inner_step_s = self.period_s / per_sample
        chosen = loaded_axes(profile, axes, pilot)
        pilots = dict(pilot or {})
        self.maps = HeldMaps()
        """The held-law maps of this loader's axes."""
        self._axes = {ax: self._axis_plant(ax, pilots.get(ax, ZERO_PILOT)) for ax in chosen}
        self._axis_list = tuple(self._axes.values())
        self.port = DbcPort(bus, codec if codec is not None else Codec(
            e2e=loader_e2e(profile.loader)), chosen)
        """The project DBC's frames in and out."""
        self._delay_s = profile.loader.transport_delay_s
        self._pending: deque[tuple[float, Axis, Command]] = deque()
        self._inbox: list[Verdict] = []
        self._origin_s = time_origin_s
        self._inner_index = 0
        self._state_slot: int | None = None
        self._started = False
        self.samples = 0
        self.tight_samples = 0
        """Samples that :meth:`run_samples` took by its fast path (diagnostics, tests)."""
        self.last_sample_s: float | None = None

    def _axis_plant(self, ax: Axis, pilot: PilotForce) -> AxisPlant:
        cfg = self.profile.axis(ax)
        params = dataclasses.replace(PlantParams.from_config(cfg, self.profile.loader),
                                     inner_step_s=self.inner_step_s)
        sup = AxisSupervisor(self.profile.loader, self.profile.mode, axis=cfg)
        return AxisPlant(ax, params, sup, pilot, self.maps, lean=self.lean)

    # ------------------------------------------------------------------ public

    @property
    def bus(self) -> Any:
        """The bus the loader's frames go over."""
        return self.port.bus

    @bus.setter
    def bus(self, bus: Any) -> None:
        self.port.bus = bus

    @property
    def codec(self) -> Codec:
        return self.port.codec

    rx_errors = _port_counter("rx_errors")
    rx_frames = _port_counter("rx_frames")
    rx_commands = _port_counter("rx_commands")
    tx_frames = _port_counter("tx_frames")
    foreign_frames = _port_counter("foreign_frames")

    @property
    def axes(self) -> tuple[Axis, ...]:
        """The loaded axes."""
        return tuple(self._axes)

    def set_pilot(self, axis: Axis, pilot: PilotForce) -> None:
        """Replace the pilot input of ``axis`` (time base: seconds since the origin)."""
        self._ax(axis).pilot = pilot

    def plant_time(self, now_s: float) -> float:
        """The plant/pilot time of ``now_s`` (seconds since the time origin)."""
        return now_s - (self._origin_s if self._origin_s is not None else now_s)

    def sample(self, now_s: float) -> None:
        """One loader sample at ``now_s`` (monotonic seconds, real or simulated).

        Drains the bus, integrates up to ``now_s``, applies the commands due at
        ``now_s`` and, on a reporting sample, sends one ``LoaderState`` per axis
        stamped ``now_s``.
        """
        self._sample(now_s, None)

    def run_samples(
        self,
        times_s: Sequence[float],
        *,
        before_send: Callable[[float], None] | None = None,
        after_send: Callable[[float], None] | None = None,
    ) -> None:
        """The samples at ``times_s`` (increasing), bit for bit ``sample(t)`` for each.

        For a caller that knows nothing reaches the loader's bus between them except
        what it checks here (the simulated world between two feel-computer frames).
        A sample takes the fast path (module docstring) where it applies, else
        :meth:`sample`'s own code. Needs a bus with ``rx_ready()`` (the in-process bus)
        for the fast path; any bus works.

        Parameters
        ----------
        times_s
            Sample instants, as :meth:`sample` takes them.
        before_send
            Called with the sample instant before the state frames of a reporting
            sample are sent (a simulated world sets its clock there).
        after_send
            Called with the sample instant after a sample that sent frames.
        """
        i, n = 0, len(times_s)
        while i < n:
            if self._fast_path_open():
                j = _held_run(self, times_s, i, before_send, after_send)
                self.tight_samples += j - i
                i = j
            if i < n:
                t = times_s[i]
                sent = self.port.tx_frames
                self._sample(t, before_send)
                if after_send is not None and self.port.tx_frames != sent:
                    after_send(t)
                i += 1

    # ------------------------------------------------------------------ the sample path

    def _sample(self, now_s: float, before_send: Callable[[float], None] | None) -> None:
        """One sample: receive, integrate, commands due, watchdog and report."""
        if self.halt is not None and self.halt(now_s):
            self.last_sample_s = now_s  # the process is stopped: nothing happens
            return
        if self._origin_s is None:
            self._origin_s = now_s
        t_rel = now_s - self._origin_s
        # 1. receive (frames are taken as arrived at this sample)
        self.port.receive(self._inbox)
        # 2. integrate with the laws that held since the previous sample
        t_now = self._integrate(t_rel)
        # 3. E2E results in arrival order; commands due now act from now on
        if self._inbox:
            self._apply_inbox(t_rel, t_now)
        pending = self._pending
        while pending and pending[0][0] <= t_rel + 1e-9:
            _, ax, msg = pending.popleft()
            self._axes[ax].command(msg, t_now)
        # 4. watchdog, report
        report = self._reporting(now_s, t_rel, before_send)
        observer = self.observer
        for a in self._axis_list:
            a.finish(t_now)
            if observer is not None:
                observer(a.axis, now_s, a.x, a.force_n)
            if report:
                self._send(a, now_s)
        self._done(now_s)

    def _integrate(self, t_rel: float) -> float:
        """Every axis up to the inner-grid instant of ``t_rel``; that instant."""
        h = self.inner_step_s
        if not self._started:
            self._started = True
            self._inner_index = round(t_rel / h)
            return self._inner_index * h
        t_prev = self._inner_index * h
        steps = round((t_rel - t_prev) / h)
        if steps > 0:
            self._inner_index += steps
            t_now = self._inner_index * h
            for a in self._axis_list:
                a.advance(t_prev, t_now)
        return self._inner_index * h

    def _apply_inbox(self, t_rel: float, t_now: float) -> None:
        """The E2E results of the frames received at this sample, in arrival order; the
        commands among them are queued, due ``transport_delay_s`` after ``t_rel``."""
        for ax, verdict in self._inbox:
            a = self._axes[ax]
            if verdict is None:
                a.frame_error(t_now)
            elif isinstance(verdict, str):
                a.foreign_sender(t_now, self.port.where(ax, verdict))
            else:
                a.sup.frame_ok()
                self._pending.append((t_rel + self._delay_s, ax, verdict))
        self._inbox.clear()

    def _reporting(self, now_s: float, t_rel: float,
                   before_send: Callable[[float], None] | None) -> bool:
        """Whether this sample reports: the first sample of each slot of ``state_every``
        samples since the origin (the multiples of ``state_every`` in a lockstep; a
        skipped sample in real time moves the state to the next sample, never loses it)."""
        slot = state_slot(t_rel, self.period_s, self.state_every)
        report = slot != self._state_slot
        self._state_slot = slot
        if report and before_send is not None:
            before_send(now_s)
        return report

    def _done(self, now_s: float) -> None:
        self.samples += 1
        self.last_sample_s = now_s
        if self.after_sample is not None:
            self.after_sample(now_s)

    # ------------------------------------------------------------------ the fast path

    def _fast_path_open(self) -> bool:
        """The fast path can take a sample now: lean, one axis, started, a bus that says
        whether it holds a frame, and no hook that must see the sample path."""
        return (self.lean and self._started and len(self._axis_list) == 1
                and self._origin_s is not None and self.port.rx_ready is not None
                and self.halt is None and self.after_sample is None)

    # ------------------------------------------------------------------ state

    def axis_state(self, axis: Axis) -> AxisReport:
        """Unquantised plant state of ``axis`` at the last sample."""
        return self._ax(axis).report(self._inner_index * self.inner_step_s)

    def supervisor(self, axis: Axis) -> AxisSupervisor:
        """The engage/watchdog state machine of ``axis`` (read-only use)."""
        return self._ax(axis).sup

    def _ax(self, axis: Axis) -> AxisPlant:
        try:
            return self._axes[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this virtual loader") from None

    def _send(self, a: AxisPlant, now_s: float) -> None:
        sup = a.sup
        x, v, f = a.x, a.v, a.force_n
        if self.report is not None:
            x, v, f = self.report(a.axis, a.t, (x, v, f))  # plant time, as the pilot's
        self.port.send_state(a.axis, (x, v, f, sup.engaged, sup.mode, sup.fault, sup.latched),
                             now_s)


# --------------------------------------------------------------------------- the fast path


def state_slot(t_rel_s: float, period_s: float, every: int) -> int:
    """The reporting slot of a sample ``t_rel_s`` after the origin: its sample index
    since the origin over ``every`` (a loader reports on the first sample of a slot)."""
    return round(t_rel_s / period_s) // every


def _held_run(ld: VirtualLoader, times_s: Sequence[float], i: int,
              before_send: Callable[[float], None] | None,
              after_send: Callable[[float], None] | None) -> int:
    """:meth:`VirtualLoader._sample` at ``times_s[i:]`` while it is the held segment's
    closed form (:class:`~loader_rt.plant.held.HeldSample`) for the loader's one axis,
    with nothing to receive, nothing due and no watchdog running out; the index of the
    first sample it did not take (every test is one the sample path would make, before
    anything changes for that sample).

    One axis (a loader of several takes the sample path: no built-in profile samples
    several axes between frames, and ``tools/bench_sim_ab.py`` measures this path on
    the one-axis ones). The stick's state stays in locals and is written back (the
    :meth:`AxisPlant.held_step` of the last sample) before a hook other than the
    observer runs and at the end; the observer is given each sample's values, as
    the sample path gives them.
    """
    (a,) = ld._axis_list
    ready, origin = ld.port.rx_ready, ld._origin_s
    assert ready is not None and origin is not None
    h = ld.inner_step_s
    idx = ld._inner_index
    seg = a.segment(idx * h, idx * h)
    if seg is None:
        return i
    until = min(seg.to_s, a.sup.watchdog_due_s())  # AxisPlant.finish's watchdog: not before
    pending = ld._pending
    due = pending[0][0] if pending else math.inf
    spans, sample = seg.spans, seg.sample
    observer, axis = ld.observer, a.axis
    period, every, slot_was = ld.period_s, ld.state_every, ld._state_slot
    x, v, force, t_now = a.x, a.v, a.force_n, a.t
    x_was = v_was = 0.0
    law = None
    j = done = i
    n = len(times_s)
    while j < n:
        now_s = times_s[j]
        if ready():
            break
        t_rel = now_s - origin
        t_prev = idx * h
        steps = round((t_rel - t_prev) / h)  # (VirtualLoader._integrate's grid)
        t1 = (idx + steps) * h
        if steps <= 0 or due <= t_rel + 1e-9 or t1 >= until:
            break
        held = spans.get(t1 - t_prev) or sample(t1 - t_prev)
        got = held.step(x, v)
        if got is None:
            break
        x_was, v_was, law = x, v, held.law
        x, v, force = got
        idx += steps
        t_now = t1
        j += 1
        slot = state_slot(t_rel, period, every)
        if slot == slot_was:
            if observer is not None:
                observer(axis, now_s, x, force)
            continue
        slot_was = slot  # a reporting sample: the state written back first
        a.held_step(x, v, law(x_was, v_was), force, t_now)
        ld._inner_index, ld._state_slot = idx, slot
        ld.samples += j - done
        ld.last_sample_s = now_s
        done = j
        if before_send is not None:
            before_send(now_s)
        if observer is not None:
            observer(axis, now_s, x, force)
        ld._send(a, now_s)
        if after_send is not None:
            after_send(now_s)
    if j > done:
        assert law is not None
        a.held_step(x, v, law(x_was, v_was), force, t_now)
        ld._inner_index, ld._state_slot = idx, slot_was
        ld.samples += j - done
        ld.last_sample_s = times_s[j - 1]
    return j
