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

Lean paths (same floats as the general code, bit for bit; ``lean=False`` turns them
off and is what ``tests/test_plant_batch.py`` compares them with): the state of an
axis lives in floats; between two commands an axis caches its drive's coefficients,
the held-law map of :func:`~loader_rt.plant.dynamics.advance` and the pilot's flat
span, and runs that closed form and the law force inline whenever every condition
``advance`` and ``law_force`` check holds (else it calls them). :meth:`run_samples`
runs a stretch of samples with nothing on the bus, no command due and no watchdog
running out in one tight loop (the simulated world between two frames); every other
sample (a loader at the frame rate samples only at frame deadlines) runs
:func:`loader_rt.plant.lean.sample_lean`, the general sample with the per-axis closed
form, watchdog test and force inline (``_sample_general`` is the reference). Nothing
here needs a particular bus; the in-process bus's ``rx_ready`` and ``send_data``
spare the empty poll and the intermediate message.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from loader_rt.bus import make_frame
from loader_rt.codec import E2E_FAILURE_KINDS, Codec
from loader_rt.config import LoaderConfig, Profile, state_samples
from loader_rt.e2e import P01Config
from loader_rt.errors import BusError, ConfigError
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ForceCommand,
    GradientCommand,
    LoaderState,
)
from loader_rt.plant.axis import AxisPlant
from loader_rt.plant.dynamics import (
    MAPS_GENERATION,
    ZERO_PILOT,
    PilotForce,
    PlantParams,
    stop_force,
)
from loader_rt.plant.lean import sample_lean
from loader_rt.plant.sensor import ReportHook
from loader_rt.plant.supervisor import AxisSupervisor, Command

__all__ = ["E2E_KINDS", "RX_ERROR_KINDS", "AxisReport", "SampleObserver", "VirtualLoader"]

SampleObserver = Callable[[Axis, float, float, float], None]
"""``(axis, now_s, position_m, force_n)`` of every sample (unquantised plant values)."""

E2E_KINDS = E2E_FAILURE_KINDS
"""Frame-error kinds that count as E2E failures for the watchdog."""

RX_ERROR_KINDS = ("foreign", "syncing", "error_frame", "remote_frame")
"""Keys of :attr:`VirtualLoader.rx_errors` besides the codec's ``REJECT_KINDS`` (the
metrics export each from zero)."""

def loader_e2e(loader: LoaderConfig) -> P01Config:
    """The loader's E2E P01 receivers.

    The loader has no receive cycle of its own (commands come at the feel
    computer's rate), so it never calls ``no_new_data``; the first frame of a
    sequence acts at once (its content still passes the plausibility rules); up to
    ``e2e_failure_limit - 1`` lost or corrupt frames in a row are tolerated (the
    watchdog's own limit), a larger counter jump re-synchronises and the frame after
    it is not applied.
    """
    return P01Config(max_delta_counter_init=max(1, min(14, loader.e2e_failure_limit)),
                     max_no_new_or_repeated_data=14, sync_counter_init=1, trust_initial=True)


_COMMAND_KINDS = (ForceCommand, GradientCommand, CentreCommand, ControlCommand)


@dataclass(frozen=True, slots=True)
class AxisReport:
    """Plant state of one axis at the last sample (unquantised), for tests and logs."""

    axis: Axis
    time_s: float
    """Plant time (seconds since the time origin)."""
    position_m: float
    velocity_m_per_s: float
    force_n: float
    """Loader force applied from this sample on: law force (limited) plus end-stop force."""
    law_force_n: float
    stop_force_n: float
    stuck: bool
    engaged: bool
    mode: CommandMode
    fault: bool
    watchdog_latched: bool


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
        Take the lean paths (closed forms inline, :meth:`run_samples`'s tight loop)
        wherever they give the same floats as the general code (default). ``False``
        runs the general code only: the reference the lean paths are tested against.
    report
        A sensor fault: maps ``(axis, t_s, (x, v, F))`` to what a state reports, ``t_s``
        the plant's time (seconds since the time origin, as the pilot inputs'); the
        stick is untouched (``loader_rt.plant.sensor``). Default: the truth.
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
    ) -> None:
        self.profile = profile
        self.report = report
        """A sensor fault (``loader_rt.plant.sensor``): what the states carry instead."""
        self.lean = lean
        self.state_every = state_every if state_every is not None else state_samples(profile)
        if self.state_every < 1:
            raise ConfigError(f"state_every must be >= 1, got {self.state_every!r}")
        self.observer = observer
        self.bus = bus
        self.codec = codec if codec is not None else Codec(e2e=loader_e2e(profile.loader))
        self.period_s = profile.loader.sample_period_s
        # A whole number of inner steps per sample (at least inner_rate_hz), so that the
        # inner grid contains every sample instant and commands act exactly at a sample.
        per_sample = max(1, math.ceil(self.period_s * profile.loader.inner_rate_hz - 1e-9))
        self.inner_step_s = self.period_s / per_sample
        chosen = tuple(axes) if axes else tuple(a.axis for a in profile.axes)
        pilots = dict(pilot or {})
        for ax in pilots:
            if ax not in chosen:
                raise ConfigError(f"pilot input given for axis {ax.label!r}, which is not loaded")
        self._axes: dict[Axis, AxisPlant] = {}
        for ax in chosen:
            cfg = profile.axis(ax)
            self._axes[ax] = AxisPlant(
                ax,
                dataclasses.replace(PlantParams.from_config(cfg, profile.loader),
                                    inner_step_s=self.inner_step_s),
                AxisSupervisor(profile.loader, profile.mode, axis=cfg),
                pilots.get(ax, ZERO_PILOT),
                self.codec.frame_id(LoaderState, ax),
                lean=lean,
            )
        self._rx_axis: dict[int, Axis] = {}
        for ax in Axis:
            for kind in _COMMAND_KINDS:
                self._rx_axis[self.codec.frame_id(kind, ax)] = ax
        # ids only this loader transmits: a frame received on one is a second sender
        self._own_ids = {a.tx_id: ax for ax, a in self._axes.items()}
        self._axis_list = tuple(self._axes.values())
        self.foreign_frames = 0
        self._delay_s = profile.loader.transport_delay_s
        self._pending: deque[tuple[float, Axis, Command]] = deque()
        self._inbox: list[tuple[Axis, Command | str | None]] = []
        self._origin_s = time_origin_s
        self._inner_index = 0
        self._state_slot: int | None = None
        self._started = False
        self.rx_errors: Counter[str] = Counter()
        """Rejected frames by kind (``crc``, ``counter``, ``length``, ``range``, ``unknown_id``)."""
        self.rx_frames = 0
        self.rx_commands = 0
        self.tx_frames = 0
        self.samples = 0
        self.tight_samples = 0
        """Samples that :meth:`run_samples` ran in its tight loop (diagnostics, tests)."""
        self.last_sample_s: float | None = None
        ready = getattr(bus, "rx_ready", None)
        self._rx_ready: Callable[[], bool] | None = ready if callable(ready) else None
        send_data = getattr(bus, "send_data", None)
        self._send_data: Callable[[int, bytes, float], None] | None = (
            send_data if callable(send_data) else None)

    # ------------------------------------------------------------------ public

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
        what it checks here (the simulated world between two feel-computer frames):
        while the bus has nothing queued, no command is due, no watchdog runs out and
        every axis stays in the held-law regime of its settled drive with a flat pilot
        force (no fade, stop, limit, friction, dead band, pilot break), a run of
        samples goes through one tight loop that carries the state in floats; any
        other sample goes through :meth:`sample`'s own code. Needs a bus with
        ``rx_ready()`` (the in-process bus) for the tight loop; any bus works.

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
            i = self._run_lean(times_s, i, before_send, after_send)
            if i < n:
                t = times_s[i]
                sent = self.tx_frames
                self._sample(t, before_send)
                if after_send is not None and self.tx_frames != sent:
                    after_send(t)
                i += 1

    def _run_lean(self, times_s: Sequence[float], i: int,
                  before_send: Callable[[float], None] | None,
                  after_send: Callable[[float], None] | None) -> int:
        """Run ``times_s[i:]`` through the tight loop while it applies; return the index of
        the first sample it did not run. Every test below is one that :meth:`_sample` (and
        the functions it calls) would make, evaluated with the same floats, before any
        state changes for that sample."""
        rx_ready, origin = self._rx_ready, self._origin_s
        if (rx_ready is None or origin is None or not self._started or self._inbox
                or not self.lean):
            return i
        axes = self._axis_list
        gen = MAPS_GENERATION[0]
        for a in axes:
            drive = a.sup.drive
            if drive is not a.d_drive:
                a.set_drive(drive)
            if (not (a.lean_advance and a.d_coeffs) or a.stuck or a.m_map is None
                    or a.m_gen != gen or a.p_pilot is not a.pilot):
                return i
        h, period, every = self.inner_step_s, self.period_s, self.state_every
        pending = self._pending
        due = pending[0][0] if pending else math.inf
        observer = self.observer
        if len(axes) == 1:
            j = self._run_lean_one(axes[0], times_s, i, due, before_send, after_send)
            self.tight_samples += j - i
            return j
        idx = self._inner_index
        j, n = i, len(times_s)
        while j < n:
            now_s = times_s[j]
            if rx_ready():
                break
            t_rel = now_s - origin
            t_prev = idx * h
            steps = round((t_rel - t_prev) / h)
            if steps <= 0 or due <= t_rel + 1e-9:
                break
            t_now = (idx + steps) * h
            span = t_now - t_prev
            for a in axes:
                mp = a.m_maps.get(span)
                if mp is None:
                    break
                a.m_span, a.m_map = span, mp
                sup = a.sup
                if (t_prev < a.d_settled_s or a.p_from > t_prev
                        or t_now >= a.p_to
                        or (sup.engaged and not sup.latched and sup.last_command_s is not None
                            and t_now - sup.last_command_s
                            >= sup.loader.watchdog_timeout_s - 1e-12)):
                    break
                if not a.held_fits(mp):
                    break
            else:
                # 2. advance: _held_law_interval's closed form (as AxisPlant.advance)
                for a in axes:
                    mp = a.m_map
                    assert mp is not None
                    a.held_step(mp, t_now)
                self._inner_index = idx = idx + steps
                # 4. report (no command, no watchdog: checked above)
                slot = round(t_rel / period) // every
                report = slot != self._state_slot
                self._state_slot = slot
                if report and before_send is not None:
                    before_send(now_s)
                for a in axes:
                    f_law = a.k * a.x + a.c * a.v + a.f  # law_force, no slew limit
                    lim = a.lim
                    f_law = lim if f_law > lim else -lim if f_law < -lim else f_law
                    a.force_n = f_law + a.stop_force_n()
                    if observer is not None:
                        observer(a.axis, now_s, a.x, a.force_n)
                    if report:
                        self._send(a, now_s)
                self.samples += 1
                self.last_sample_s = now_s
                if report and axes and after_send is not None:
                    after_send(now_s)
                j += 1
                continue
            break
        self.tight_samples += j - i
        return j

    def _run_lean_one(self, a: AxisPlant, times_s: Sequence[float], i: int, due: float,
                      before_send: Callable[[float], None] | None,
                      after_send: Callable[[float], None] | None) -> int:
        """:meth:`_run_lean` for one axis, its state and constants in locals (the same
        tests and the same floats; written back before anything can look at them)."""
        rx_ready, origin = self._rx_ready, self._origin_s
        assert rx_ready is not None and origin is not None
        mp = a.m_map
        assert mp is not None
        m0, m1, m2, m3, m4, m5 = mp[:6]  # A^n, S_n g (A^(n-1), S_(n-1) g: _write_back)
        b0, b1, b2, b3, b4, b5 = mp[12:]
        k, c, f, lim, travel, kstop = a.k, a.c, a.f, a.lim, a.travel, a.kstop
        u = a.p_value - f
        au, af = abs(u), abs(f)
        travel_in, lim_in = a.travel_in, a.lim_in
        maps_get, settled, p_from, p_to = a.m_maps.get, a.d_settled_s, a.p_from, a.p_to
        sup = a.sup
        armed = sup.engaged and not sup.latched and sup.last_command_s is not None
        last = sup.last_command_s if sup.last_command_s is not None else 0.0
        wd_s = sup.loader.watchdog_timeout_s - 1e-12
        h, period, every = self.inner_step_s, self.period_s, self.state_every
        observer, axis = self.observer, a.axis
        idx, slot_was = self._inner_index, self._state_slot
        x, v = a.x, a.v
        x_was = v_was = 0.0
        t_now = a.t
        j, n = i, len(times_s)
        while j < n:
            now_s = times_s[j]
            if rx_ready():
                break
            t_rel = now_s - origin
            t_prev = idx * h
            steps = round((t_rel - t_prev) / h)
            if steps <= 0 or due <= t_rel + 1e-9:
                break
            t1 = (idx + steps) * h
            if (maps_get(t1 - t_prev) is not mp or t_prev < settled or p_from > t_prev or t1 >= p_to
                    or (armed and t1 - last >= wd_s)):
                break
            ax, av = abs(x), abs(v)
            if b0 * ax + b1 * av + b2 * au > travel_in or af + b3 * ax + b4 * av + b5 * au > lim_in:
                break
            x_was, v_was = x, v
            x = m0 * x_was + m1 * v_was + m4 * u
            v = m2 * x_was + m3 * v_was + m5 * u
            idx += steps
            t_now = t1
            f_law = k * x + c * v + f  # law_force, no slew limit
            f_law = lim if f_law > lim else -lim if f_law < -lim else f_law
            force = f_law + (kstop * (x - travel) if x > travel else
                             kstop * (x + travel) if x < -travel else 0.0)
            if observer is not None:
                observer(axis, now_s, x, force)
            slot = round(t_rel / period) // every
            j += 1
            if slot != slot_was:
                slot_was = slot
                self._write_back(a, j - i, x, v, x_was, v_was, t_now, force, idx, slot, now_s)
                i = j
                if before_send is not None:
                    before_send(now_s)
                self._send(a, now_s)
                if after_send is not None:
                    after_send(now_s)
        if j > i:
            self._write_back(a, j - i, x, v, x_was, v_was, t_now, force, idx, slot_was,
                             times_s[j - 1])
        return j

    def _write_back(self, a: AxisPlant, count: int, x: float, v: float, x_was: float,
                    v_was: float, t_s: float, force_n: float, idx: int, slot: int | None,
                    now_s: float) -> None:
        """The state after ``count`` tight-loop samples of one axis (the held law's force
        over the last inner step from the state before it, as _held_law_interval)."""
        a.x, a.v, a.t, a.force_n, a._state = x, v, t_s, force_n, None
        if a.k == 0.0 and a.c == 0.0:
            a.law = a.f
        else:
            mp = a.m_map
            assert mp is not None
            u = a.p_value - a.f
            a.law = (a.k * (mp[6] * x_was + mp[7] * v_was + mp[10] * u)
                     + a.c * (mp[8] * x_was + mp[9] * v_was + mp[11] * u) + a.f)
        self._inner_index = idx
        self._state_slot = slot
        self.samples += count
        self.last_sample_s = now_s

    def _sample(self, now_s: float, before_send: Callable[[float], None] | None) -> None:
        if self.lean:
            sample_lean(self, now_s, before_send)
        else:
            self._sample_general(now_s, before_send)

    def _sample_general(self, now_s: float, before_send: Callable[[float], None] | None) -> None:
        """The general sample (the reference of :func:`~loader_rt.plant.lean.sample_lean`)."""
        if self._origin_s is None:
            self._origin_s = now_s
        t_rel = now_s - self._origin_s
        t_prev = self._inner_index * self.inner_step_s
        axes = self._axes
        # 1. receive (frames are taken as arrived at this sample); a bus that can say
        # it has nothing for us (the in-process bus) spares the empty recv
        ready = self._rx_ready
        if ready is None or ready():
            recv = self.bus.recv
            while (frame := recv(timeout=0)) is not None:
                if frame.is_error_frame or frame.is_remote_frame:
                    self.rx_errors["error_frame" if frame.is_error_frame else "remote_frame"] += 1
                    continue
                self._receive(frame.arbitration_id, bytes(frame.data), extended=frame.is_extended_id)
        # 2. integrate with the laws that held since the previous sample
        if self._started:
            steps = round((t_rel - t_prev) / self.inner_step_s)
            if steps > 0:
                self._inner_index += steps
                t_now = self._inner_index * self.inner_step_s
                for a in axes.values():
                    a.advance(t_prev, t_now)
        else:
            self._started = True
            self._inner_index = round(t_rel / self.inner_step_s)
        t_now = self._inner_index * self.inner_step_s
        # 3. E2E results in arrival order; commands due now act from now on
        pending = self._pending
        if self._inbox:
            self._apply_inbox(t_rel, t_now)
        while pending and pending[0][0] <= t_rel + 1e-9:
            _, ax, msg = pending.popleft()
            a = axes[ax]
            a.sup.command(msg, t_now, a.law_now(t_now), a.x, a.v)
        # 4. watchdog, report (every state_every-th sample since the origin)
        # a state at the first sample of each slot of state_every samples: the
        # multiples of state_every in a lockstep; a skipped sample in real time
        # (an overrun) moves the state to the next sample, it is never lost
        slot = round(t_rel / self.period_s) // self.state_every
        report = slot != self._state_slot
        self._state_slot = slot
        observer = self.observer
        if report and before_send is not None:
            before_send(now_s)
        for a in axes.values():
            if a.sup.watchdog_expired(t_now):
                a.sup.tick(t_now, a.law_now(t_now), a.x, a.v)
            a.force_n = a.force_now(t_now)
            if observer is not None:
                observer(a.axis, now_s, a.x, a.force_n)
            if report:
                self._send(a, now_s)
        self.samples += 1
        self.last_sample_s = now_s

    def _apply_inbox(self, t_rel: float, t_now: float) -> None:
        """The E2E results of the frames received at this sample, in arrival order; the
        commands among them are queued, due ``transport_delay_s`` after ``t_rel``."""
        axes, pending = self._axes, self._pending
        for ax, maybe in self._inbox:
            a = axes[ax]
            if maybe is None:
                a.sup.frame_error(t_now, a.law_now(t_now), a.x, a.v)
                continue
            if isinstance(maybe, str):  # "foreign" (own state id) or "conflict" (command id)
                where = self.codec.message_name(a.tx_id) if maybe == "foreign" else \
                    "a command id (same alive counter, other content)"
                a.sup.foreign_sender(t_now, a.law_now(t_now), where, a.x, a.v)
                continue
            a.sup.frame_ok()
            pending.append((t_rel + self._delay_s, ax, maybe))
        self._inbox.clear()

    def axis_state(self, axis: Axis) -> AxisReport:
        """Unquantised plant state of ``axis`` at the last sample."""
        a = self._ax(axis)
        s, sup = a.state, a.sup
        t = self._inner_index * self.inner_step_s
        f_law = a.law_now(t)
        return AxisReport(
            axis=axis,
            time_s=t,
            position_m=s.position_m,
            velocity_m_per_s=s.velocity_m_per_s,
            force_n=f_law + stop_force(a.params, s.position_m),
            law_force_n=f_law,
            stop_force_n=stop_force(a.params, s.position_m),
            stuck=s.stuck,
            engaged=sup.engaged,
            mode=sup.mode,
            fault=sup.fault,
            watchdog_latched=sup.latched,
        )

    def supervisor(self, axis: Axis) -> AxisSupervisor:
        """The engage/watchdog state machine of ``axis`` (read-only use)."""
        return self._ax(axis).sup

    # ------------------------------------------------------------------ internals

    def _ax(self, axis: Axis) -> AxisPlant:
        try:
            return self._axes[axis]
        except KeyError:
            raise ConfigError(f"axis {axis.label!r} is not loaded by this virtual loader") from None

    def _receive(self, arb_id: int, data: bytes, *, extended: bool = False) -> None:
        self.rx_frames += 1
        if not extended and arb_id in self._own_ids:
            self.foreign_frames += 1
            self.rx_errors["foreign"] += 1
            self._inbox.append((self._own_ids[arb_id], "foreign"))
            return
        rec = self.codec.receive(arb_id, data, is_extended_id=extended)
        if rec.kind is not None:
            self.rx_errors[rec.kind] += 1
            ax = self._rx_axis.get(arb_id)
            if ax is not None and ax in self._axes:
                if rec.kind == "conflict":  # same counter, other content: two senders
                    self.foreign_frames += 1
                    self._inbox.append((ax, "conflict"))
                elif rec.kind in E2E_KINDS:
                    self._inbox.append((ax, None))
            return
        msg = rec.message
        if not rec.usable:
            self.rx_errors["syncing"] += 1
            return
        if not isinstance(msg, _COMMAND_KINDS):
            return  # state frames of another loader, FeelTiming: not for us
        if msg.axis in self._axes:
            self.rx_commands += 1
            self._inbox.append((msg.axis, msg))

    def _send(self, a: AxisPlant, now_s: float) -> None:
        sup = a.sup
        # LoaderState(axis, position, velocity, force, engaged, mode, fault, watchdog
        # latched), encoded without building the message (every reporting sample)
        x, v, f = a.x, a.v, a.force_n
        if self.report is not None:
            x, v, f = self.report(a.axis, a.t, (x, v, f))  # plant time, as the pilot's
        arb_id, data = self.codec.encode_values(
            LoaderState, a.axis, (x, v, f, sup.engaged, sup.mode, sup.fault, sup.latched),
            clip=True)
        try:
            if self._send_data is not None:  # the in-process bus: no intermediate message
                self._send_data(arb_id, data, now_s)
            else:
                self.bus.send(make_frame(arb_id, data, timestamp=now_s))
        except Exception as err:  # python-can backends raise their own error types
            raise BusError(f"virtual loader cannot send {self.codec.message_name(arb_id)}: "
                           f"{err}") from err
        self.tx_frames += 1
