"""``loader-rt run``: open the bus, engage, run frames, fade out, report.

With ``sim`` the virtual loader runs in this process on an in-process
``virtual`` bus: in lockstep on a simulated clock (deterministic, as fast as
the CPU allows) or in real time beside the feel computer on its own
scheduler.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import itertools
import math
import os
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loader_rt.analysis.identify import sampled_loop_order
from loader_rt.bus import Bus, log_frame, open_bus, open_log_writer, shutdown_bus
from loader_rt.config import BusConfig, Profile
from loader_rt.errors import AnalysisError, BusClosedError, BusError, LogWriteError
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.factory import open_flight_model
from loader_rt.flight.link import LinkEventKind
from loader_rt.flight.model import FlightModel
from loader_rt.messages import Axis, CommandMode
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Sine, Step, parse_input
from loader_rt.runtime import guard, rt, signals
from loader_rt.runtime.budget import check_budget
from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker, SleepTicker, Ticker
from loader_rt.runtime.loop import FeelLoop, LoopEvent, LoopEventKind
from loader_rt.runtime.metrics import DEFAULT_CACHE_S, BusTally, LoopMetricsServer, MetricsAddress
from loader_rt.runtime.notify import Notifier
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.sim import Shifted, SimWorld
from loader_rt.runtime.summary import step_summary
from loader_rt.runtime.timerfd import TimerfdTicker
from loader_rt.runtime.timerfd import available as timerfd_available

_sim_ids = itertools.count()

SIM_LOG_CHANNEL = "lrtsim0"
"""The channel a simulated run's log names (the in-process bus's own name is unique per
run): one name every run, a valid Linux interface name (<= 15 characters), so can-utils
replays the log with ``canplayer vcan0=lrtsim0 -I run.log``."""

TRACE_WINDOW_S = 60.0
"""Longest stretch of a simulated run traced for its summary and ``--plot``: the
first 60 s (frame-rate and loader-rate traces, per axis). The step response the
summary identifies settles within a few seconds on every built-in profile, so the
figures of a longer run are those of its first window, exactly (a run of 1e9 s
holds the same ~3 MB of traces on ``three-axis-1khz`` as a run of 60 s); the
frame statistics (frames, overruns, wake and compute quantiles) are streaming
counters and HDR histograms over the whole run."""


def trace_samples(profile: Profile) -> int:
    """Loader samples per axis in :data:`TRACE_WINDOW_S` plus the fade-out."""
    return math.ceil((TRACE_WINDOW_S + profile.fade_out_s + 1.0)
                     / profile.loader.sample_period_s) + 2

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Each one stops the daemon cleanly: fade out, DISENGAGE, the shutdown announcement,
summary, exit 0 (5 if it never engaged; SIGHUP is not a reload: a feel computer does not
change its configuration under a pilot's hand; systemd's ``reload`` is a restart). From
the summary on they are ignored."""


@dataclass(frozen=True)
class RunOptions:
    """How to run (everything else is in the :class:`Profile`)."""

    sim: bool = False
    simulated_clock: bool = False
    duration_s: float | None = None
    pilot: str = "none"
    log_path: Path | None = None
    ticker: str = "auto"
    """``auto`` (timerfd on Linux), ``timerfd`` or ``sleep``."""
    spin_s: float = 0.0
    rt: rt.RtOptions = field(default_factory=rt.RtOptions)
    allow_unstable: bool = False
    rearm_after_s: float | None = None
    """Healthy time before an automatic recovery attempt (None: the profile's)."""
    rearm_attempts: int | None = None
    """Automatic recovery attempts (None: the profile's; 0: operator re-arm only)."""
    settle_s: float = 0.5
    """Simulation: quiet time after engagement before the pilot input starts."""
    switch_mode_at_s: float | None = None
    """Simulation: switch to the other command mode at this time (bumpless test)."""
    force_log: bool = False
    """Overwrite an existing ``log_path`` (refused otherwise)."""
    log_failure: str = "continue"
    """A log that cannot be written: ``continue`` controlling without it (loud warning,
    an event) or ``stop`` (fade out, exit 4)."""
    plot_path: Path | None = None
    """Simulation: time histories of stick, force, n_z (and q) as a PNG."""
    flight: FlightConfig | None = None
    """A flight model drives the feel (``loader_rt.flight``): JSBSim in-process or a
    simulator over FlightGear's native UDP protocols."""
    sim_interface: str = "loader-rt-inproc"
    """Simulation: python-can interface of the in-process bus (``virtual`` also works)."""
    metrics: MetricsAddress | None = None
    """Serve Prometheus metrics here for the whole run (``loader_rt.runtime.metrics``)."""
    metrics_name: str = ""
    """The metrics' ``loader`` label (empty: the profile's name)."""
    metrics_cache_s: float = DEFAULT_CACHE_S
    """The exposition is rendered at most this often (``--metrics-cache-ms``)."""


def _ticker(options: RunOptions) -> Ticker:
    kind = options.ticker
    if kind == "auto":
        kind = "timerfd" if timerfd_available() else "sleep"
    if kind == "timerfd":
        return TimerfdTicker(spin_s=options.spin_s)
    return SleepTicker(spin_s=options.spin_s)


def _pilot_timing(profile: Profile, options: RunOptions) -> tuple[float, float]:
    """Nominal pilot start (a frame instant after engagement) and the ``@async`` instant."""
    t = profile.period_s
    engaged = profile.loader.fade_in_s * 2 + 2 * t + options.settle_s
    n = math.ceil(engaged / t) + 1
    start = n * t
    return start, start - t / 2


class Daemon:
    """One run of the feel computer (see :func:`run`)."""

    def __init__(
        self,
        profile: Profile,
        options: RunOptions,
        *,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.profile = profile
        self.options = options
        self.say = say or (lambda text: print(f"loader-rt run: {text}", file=sys.stderr))
        self.warnings: list[str] = []
        self.designs: dict[Axis, Any] = {}
        self.axis_designs: dict[Axis, Any] = {}
        """Compensated mode: every design of every axis, made once (guard and law tables)."""
        # the bus budget, before anything is opened (one-line ConfigError above the limit)
        self.budget = check_budget(profile, switch_mode=options.switch_mode_at_s is not None
                                   and profile.mode is CommandMode.GRADIENT)
        if profile.compensated:
            # a refused design is a one-line StabilityError, before anything is opened
            self.axis_designs = guard.compensated_designs(profile)
            self.designs = {axis: d.centre for axis, d in self.axis_designs.items()}
        elif profile.mode is CommandMode.LEGACY:
            self.warnings = guard.check_legacy(profile, allow_unstable=options.allow_unstable)
            if options.flight is not None:  # every gradient the q-feel schedule can reach
                self.warnings += guard.check_schedules(profile, options.flight,
                                                       allow_unstable=options.allow_unstable)
        self.pilot_start_s, self.async_time_s = _pilot_timing(profile, options)
        base = parse_input(options.pilot, async_time_s=0.0)
        self.pilot_kind = options.pilot.split(":", 1)[0].lower()
        self.pilot: PilotForce = base
        self.step_time_s: float | None = None
        self.step_amplitude_n: float | None = None
        if isinstance(base, Step):
            when = self.async_time_s if base.asynchronous else self.pilot_start_s + base.t_step_s
            self.pilot = Step(base.amplitude_n, when, asynchronous=base.asynchronous)
            self.step_time_s, self.step_amplitude_n = when, base.amplitude_n
        elif isinstance(base, Sine) or options.pilot.strip().lower() != "none":
            self.pilot = Shifted(base, self.pilot_start_s)
        self.notifier = Notifier()
        self._writer: Any = None
        self.world: SimWorld | None = None
        self.loop: FeelLoop | None = None
        self.scheduler: FrameScheduler | None = None
        self._buses: list[Bus] = []
        self.flight: FlightModel | None = None
        self._stop_signal: str | None = None
        self._stopped_at_start_up = False
        self._late_signal = False
        self.outcome = "completed"
        """How the run ended: ``completed`` (its duration), ``stopped`` (a stop signal),
        ``never_engaged`` (frames ran, but the loader never confirmed every axis
        running), ``bus_lost``, ``log_failed`` (see ``loader_rt.cli.run.EXIT_CODES``)."""
        self.log_failure: str | None = None
        self.log_frames = 0
        self._fade_budget_s = profile.fade_out_s + 1.0
        self.summary: dict[str, Any] | None = None
        self._ready_sent = False
        self._events_said = 0
        self._stop_deadline: float | None = None
        self._tally: BusTally | None = BusTally() if options.metrics is not None else None

    # -------------------------------------------------------------- set-up

    def _open(self, config: BusConfig) -> Bus:
        bus = open_bus(config)
        self._buses.append(bus)
        return bus

    def _sink(self, channel: str, *, epoch_s: float = 0.0
              ) -> Callable[[int, bytes, float, bool], None] | None:
        """Where every frame goes: the metrics' tally (at ``t``) and the log (at
        ``epoch_s + t``: a simulated run's log starts at the wall-clock time it started,
        not in 1970), labelled ``channel``."""
        tally = self._tally
        if self._writer is None:
            return tally

        def sink(arb_id: int, data: bytes, t: float, is_rx: bool) -> None:
            if tally is not None:  # the metrics' bus load
                tally(arb_id, data, t, is_rx)
            writer = self._writer
            if writer is None or self.log_failure is not None:
                return
            try:
                log_frame(writer, arb_id, data, epoch_s + t, is_rx=is_rx, channel=channel)
                self.log_frames += 1
            except LogWriteError as err:
                self._log_failed(err)

        return sink

    def _log_failed(self, err: LogWriteError) -> None:
        """The log cannot be written (full disk, I/O error): an event, a loud warning,
        and the loop keeps controlling; with ``log_failure = "stop"`` it fades out."""
        self.log_failure = str(err)
        policy = self.options.log_failure
        self.say(f"warning: {err}: logging disabled"
                 + ("; fading out (--log-failure stop)" if policy == "stop" else
                    "; the run goes on (--log-failure stop to fade out instead)"))
        if self.loop is not None:
            self.loop.events.add(LoopEvent(self.loop.clock.now(), LoopEventKind.LOG_FAILED,
                                           None, str(err)))
            if policy == "stop":
                self.outcome = "log_failed"
                self.loop.request_stop()

    async def run(self, report: Callable[[dict[str, Any]], Awaitable[None] | None] | None = None,
                  *, after_signals: Any = None) -> dict[str, Any]:
        """Run until the duration ends or a signal arrives; return the summary.

        The signal handlers are installed before anything is opened and replaced only
        after the buses and the log are closed and ``report`` (the CLI's printing of
        the summary) has run: a signal in that window changes nothing. They are
        replaced in one ``signal.signal`` call each by ``after_signals`` (the CLI's
        ``SIG_IGN``: a signal after the summary cannot change the exit code) or, if
        None, by the handlers that were there before; never by the default action
        in between. The metrics server (``options.metrics``) listens before anything
        is opened (a port in use is a one-line ``ConfigError``) until after ``report``."""
        metrics = await self._serve_metrics()
        installed = self._install_signals()
        try:
            summary = await self._run()
            if report is not None:
                done = report(summary)
                if inspect.isawaitable(done):  # e.g. a last scrape of the final figures
                    await done
            return summary
        finally:
            signals.hand_over(installed, after_signals)
            if metrics is not None:
                await metrics.aclose()

    async def _serve_metrics(self) -> LoopMetricsServer | None:
        address = self.options.metrics
        if address is None or self._tally is None:
            return None
        from loader_rt.runtime.exporter import DaemonCollector  # prometheus-client: only here
        from loader_rt.runtime.metrics import FramePace, serve_metrics_loop

        profile = self.profile
        name = self.options.metrics_name or profile.name
        collector = DaemonCollector(
            name,
            loop=lambda: self.loop,
            stats=lambda: self.scheduler.stats if self.scheduler is not None else None,
            log=lambda: self._writer, tally=self._tally, flight=lambda: self.flight,
            bitrate_bps=profile.bus.bitrate, load_limit=profile.bus.load_limit,
            info={"profile": profile.name,
                  "clock": "simulated" if self.options.simulated_clock else "real"})
        pace = None if self.options.simulated_clock else FramePace(  # right after frames
            lambda: self.scheduler.stats if self.scheduler is not None else None,
            profile.period_s)
        server = await serve_metrics_loop(address, [collector], pace=pace, name=name,
                                          cache_s=self.options.metrics_cache_s)
        self.say(f"metrics on {server.url}")
        return server

    async def _run(self) -> dict[str, Any]:
        profile, options = self.profile, self.options
        for text in self.warnings:
            self.say(f"warning: {text}")
        if options.log_path is not None:
            self._writer = open_log_writer(options.log_path, force=options.force_log)
        try:
            if options.flight is not None:
                # trimmed (or the simulator's first packets received) before anything engages
                self.flight = await open_flight_model(options.flight, profile.period_s)
            if options.sim:
                return await self._run_sim()
            bus_cfg = profile.bus
            bus = self._open(bus_cfg)
            ticker = _ticker(options)
            return await self._run_loop(bus, ticker, sink=self._sink(bus_cfg.channel), wall=True,
                                        time_origin_s=time.monotonic())
        finally:
            # the record first: a dead transport often fails its shutdown too
            if self._writer is not None:
                try:
                    self._writer.stop()
                except LogWriteError as err:
                    if self.log_failure is None:
                        self.say(f"warning: {err}")
            for bus in self._buses:
                try:
                    shutdown_bus(bus)
                except BusError as err:
                    self.say(f"warning: {err}")
            if self.flight is not None:
                self.flight.close()
            self.notifier.close()

    async def _run_sim(self) -> dict[str, Any]:
        profile, options = self.profile, self.options
        channel = f"loader-rt-sim-{os.getpid()}-{next(_sim_ids)}"
        # the zero-copy in-process bus (loader_rt.inproc_bus); frames keep the stamp their
        # sender gave them (simulated time in the lockstep), so the feel computer judges a
        # state's age from it as on a real bus
        cfg = BusConfig(interface=options.sim_interface, channel=channel,
                        kwargs=(("preserve_timestamps", options.simulated_clock),))
        fc_bus = self._open(cfg)
        loader_bus = self._open(cfg)
        pilots = {a.axis: self.pilot for a in profile.axes}
        loader = VirtualLoader(profile, loader_bus, pilot=pilots)
        if options.simulated_clock:
            clock = SimulatedClock()
            tap = self._open(cfg)
            self.world = SimWorld(loader, clock, tap=tap,
                                  sink=self._sink(SIM_LOG_CHANNEL, epoch_s=time.time()),
                                  trace_limit=trace_samples(profile))
            ticker = SimulatedTicker(clock, advance_before=self.world.advance_before)
            return await self._run_loop(  # the tap logs; the loop's own frames feed the metrics
                fc_bus, ticker, after_publish=self.world.advance_to, sink=self._tally, wall=False
            )
        # real time: the loader runs on its own scheduler in the same event loop
        loader_sched = FrameScheduler(loader.period_s, _ticker(RunOptions()))
        t_start = time.monotonic()
        stop_loader = asyncio.Event()

        def loader_frame(tick: FrameTick) -> None:
            loader.sample(tick.deadline_s - t_start)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(loader_sched.run(loader_frame, stop=stop_loader, start_delay_s=0.0))
            try:
                summary = await self._run_loop(
                    fc_bus, _ticker(options), sink=self._sink(SIM_LOG_CHANNEL), wall=True,
                    time_origin_s=t_start,
                )
            finally:
                stop_loader.set()
        return summary

    # -------------------------------------------------------------- the loop

    async def _run_loop(
        self,
        bus: Bus,
        ticker: Ticker,
        *,
        after_publish: Callable[[float], None] | None = None,
        sink: Callable[[int, bytes, float, bool], None] | None,
        wall: bool,
        time_origin_s: float = 0.0,
    ) -> dict[str, Any]:
        profile, options = self.profile, self.options
        rt_done = rt.apply(options.rt)
        for line in rt_done:
            self.say(line)
        scheduler = FrameScheduler(
            profile.period_s, ticker, idle_gc=0.3 if options.rt.freeze_gc else None
        )
        self.scheduler = scheduler
        trace_frames = 0
        if options.sim and options.duration_s is not None and (
                self.step_time_s is not None or options.flight is not None
                or options.plot_path is not None):
            # the run, then the fade-out (bounded by its budget), up to TRACE_WINDOW_S:
            # a longer run keeps its first window (the step response), see TRACE_WINDOW_S
            trace_frames = math.ceil((min(options.duration_s, TRACE_WINDOW_S)
                                      + profile.fade_out_s + 1.0) / profile.period_s) + 2
        loop = FeelLoop(
            profile,
            bus,
            clock=ticker.clock,
            stats=scheduler.stats,
            after_publish=after_publish,
            sink=sink,
            rearm_after_s=options.rearm_after_s,
            rearm_attempts=options.rearm_attempts,
            wall_clock=time.time if wall else ticker.clock.now,
            trace_capacity=trace_frames,
            flight=self.flight,
            flight_config=options.flight,
            compensated_designs=self.axis_designs,
        )
        self.loop = loop
        stop = asyncio.Event()
        if self._stop_signal is not None:  # a signal arrived during start-up: never engage
            loop.request_stop()
            self._stop_deadline = ticker.clock.now() + profile.fade_out_s + 1.0
        t_origin = time_origin_s if wall else 0.0
        duration = options.duration_s
        status_every = max(1, round(1.0 / profile.period_s))
        watchdog_every = max(1, round(0.25 / profile.period_s))
        switch_at = options.switch_mode_at_s
        link = options.flight is not None and options.flight.link_spec is not None

        def frame(tick: FrameTick) -> None:
            loop.frame(tick)
            t_rel = tick.deadline_s - t_origin
            if switch_at is not None and t_rel >= switch_at and loop.frames_since_switch is None:
                other = (
                    CommandMode.GRADIENT if loop.mode is CommandMode.LEGACY else CommandMode.LEGACY
                )
                loop.request_mode(other)
                loop.frames_since_switch = 0
            if duration is not None and t_rel >= duration and self._stop_deadline is None:
                loop.request_stop()
                self._stop_deadline = tick.deadline_s + self._fade_budget_s
            if loop.stopped:
                stop.set()
            if self._stop_deadline is not None and tick.deadline_s > self._stop_deadline:
                stop.set()  # fade-out did not finish in time: stop anyway
            confirmed = loop.confirmed  # every axis RUNNING, the loader confirming it
            if not self._ready_sent and confirmed:
                self._ready_sent = True
                self.notifier.ready(self._status(loop))
                self._event(tick.deadline_s, LoopEventKind.READY)
            n = loop.frames
            # WATCHDOG=1 says "the loop is alive and in control of its safety": frames on
            # time and every axis in a phase the loop controls (RUNNING, a recovery, the
            # safe law, a stop's fade), not "every axis is healthy" (a loader hang must not
            # get the daemon killed in the middle of its recovery). Sent from the frame
            # itself: a stuck loop sends none.
            if (n % watchdog_every == 0 and loop.in_control
                    and scheduler.stats.last_wake_latency_s < profile.period_s):
                self.notifier.watchdog()
            if n % status_every == 0:
                self.notifier.status(self._status(loop))
                if link:
                    self._say_link_events(loop)

        try:
            stats = await scheduler.run(frame, stop=stop)
            loop.flush()  # the disengage queued by the last frame
            if loop.stopped:  # every axis disengaged: say so, the bus goes quiet on purpose
                loop.announce_stopped()
        except BusClosedError as err:
            # the transport is gone: nothing more can be sent; the loader's own watchdog
            # takes it to its safe state. End with the record and the summary intact.
            self.outcome = "bus_lost"
            self.say(f"error: {err}")
            loop.events.add(LoopEvent(ticker.clock.now(), LoopEventKind.BUS_LOST, None, str(err)))
            stats = scheduler.stats
        finally:
            self.notifier.stopping()
        if not self._ready_sent and self.outcome in ("completed", "stopped") \
                and not self._stopped_at_start_up:
            self.outcome = "never_engaged"
            self.say("error: never engaged: the loader did not confirm every axis running "
                     "before the run ended (no loader answering on this bus, one latched "
                     "until an operator re-arm, or a run shorter than the engagement)")
        self.summary = self._summary(loop, stats, t_origin)
        return self.summary

    def _say_link_events(self, loop: FeelLoop) -> None:
        """The simulator link's events since the last call, as warnings on stderr
        (lost, faded, implausible, version) or notes (back, restarted); once a second."""
        total = len(loop.events) + loop.events.dropped
        new = min(total - self._events_said, len(loop.events))
        self._events_said = total
        if new <= 0:
            return
        for e in list(loop.events)[-new:]:
            if isinstance(e.kind, LinkEventKind):
                quiet = e.kind in (LinkEventKind.LINK_BACK, LinkEventKind.LINK_RESTARTED)
                self.say(("" if quiet else "warning: ") + e.text)

    def _on_signal(self, sig: int) -> None:
        """SIGINT, SIGTERM, SIGHUP: a clean stop (fade out, DISENGAGE, summary, exit 0).
        Before the loop exists the run ends before anything engages (outcome
        ``stopped``, said on stderr); a second signal while fading changes nothing (the
        fade-out is what keeps the pilot safe); one after the summary is ignored."""
        name = signal.Signals(sig).name
        if self.summary is not None:  # said once: a storm of them must not flood stderr
            if not self._late_signal:
                self._late_signal = True
                self.say(f"{name} after the run ended: ignored")
            return
        if self._stop_signal is not None:
            self.say(f"{name}: already stopping")
            return
        self._stop_signal = name
        self.outcome = "stopped"
        loop, scheduler = self.loop, self.scheduler
        if loop is None or scheduler is None:
            self._stopped_at_start_up = True
            self.say(f"{name} during start-up: stopping before anything engages")
            return
        self.say(f"{name}: fading out over {self.profile.fade_out_s:g} s")
        loop.request_stop()
        self._stop_deadline = scheduler.ticker.clock.now() + self._fade_budget_s

    def _on_rearm(self) -> None:
        """SIGUSR1: the operator re-arm (harmless before anything is engaged)."""
        if self.loop is not None:
            self.loop.request_rearm()
        else:
            self.say("SIGUSR1 during start-up: nothing to re-arm yet")

    def _install_signals(self) -> signals.Handlers:
        """The stop and re-arm handlers (:mod:`loader_rt.runtime.signals`: never the
        default action in between); returns the dispositions they replaced."""
        callbacks: dict[signal.Signals, Callable[[], None]] = {
            sig: functools.partial(self._on_signal, sig) for sig in STOP_SIGNALS}
        callbacks[signal.SIGUSR1] = self._on_rearm
        return signals.take_over(callbacks)

    def _event(self, t: float, kind: LoopEventKind, detail: str = "") -> None:
        assert self.loop is not None
        self.loop.events.add(LoopEvent(t, kind, None, detail))

    def _status(self, loop: FeelLoop) -> str:
        st = self.scheduler.stats if self.scheduler else None
        if st is None:
            return ""
        return (
            f"{loop.mode.name.lower()} T={self.profile.period_s * 1e3:g}ms frames={st.frames} "
            f"overruns={st.overruns} missed={st.missed} "
            f"wake p99={st.wake_latency.percentile_us(99):.0f}us "
            f"axes={','.join(f'{k}:{v}' for k, v in loop.phases().items())}"
        )

    # -------------------------------------------------------------- summary

    def _compensated_figures(self, rt_: Any, design: Any, t_origin: float,
                             t_end: float) -> dict[str, Any]:
        """The compensated loop's pair, identified from the frame-rate response with an
        ARX fit of the loop's characteristic order (the sampled loop's own order, as for
        legacy mode), taking the root nearest the designed pair, beside the design."""
        from loader_rt.analysis.identify import fit_pair  # only compensated runs need it

        assert self.step_time_s is not None and self.step_amplitude_n
        t = np.asarray(rt_.trace.time_s) - t_origin
        x = np.asarray(rt_.trace.position_m)
        sel = (t >= self.step_time_s - 1e-9) & (t <= t_end)
        from loader_rt.analysis.compensated import closed_loop_poles, target_s

        s_target = target_s(design)
        out: dict[str, Any] = {
            "design_omega_n": round(abs(s_target), 4),
            "design_zeta": round(-s_target.real / abs(s_target), 4),
            "design_poles_abs_z": sorted((round(float(abs(z)), 4)
                                          for z in closed_loop_poles(design)), reverse=True),
        }
        try:
            mode = fit_pair(x[sel], design)
        except AnalysisError:
            return out
        if math.isfinite(mode.omega_n_rad_per_s):
            omega_c = design.omega_c_rad_per_s
            out.update(omega_n=round(mode.omega_n_rad_per_s, 4), zeta=round(mode.zeta, 4),
                       frequency_ratio=round(mode.omega_n_rad_per_s / omega_c, 4),
                       response="oscillatory")
        return out

    def _aircraft(self, loop: FeelLoop, t_origin: float) -> dict[str, Any]:
        """The ``aircraft`` block: model, condition, trim, n_z peak/steady, stick force
        per g (``loader_rt.flight.summary``), the flight model's frame cost and counters."""
        from loader_rt.flight.summary import aircraft_block

        cfg, model = self.options.flight, self.flight
        assert cfg is not None and model is not None
        trim = model.trim_state  # a link: measured from the simulator's settled data
        nz = loop.flight_trace.position_m  # (time, n_z, q) rows: n_z is the second
        pitch = loop.axes.get(Axis.PITCH)
        after = self.step_time_s if self.step_time_s is not None else 0.0
        t = loop.flight_trace.time_s
        nz_after = [n for tt, n in zip(t, nz, strict=True) if tt - t_origin >= after]
        force: list[float] = []
        if pitch is not None:
            force = [f for tt, f in zip(pitch.trace.time_s, pitch.trace.command_n, strict=True)
                     if tt - t_origin >= after]
        stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
        if stop is not None:  # the steady part ends where the fade-out starts
            n_keep = sum(1 for tt in t if after <= tt - t_origin < stop.t_s - t_origin)
            nz_after, force = nz_after[:n_keep], force[:n_keep]
        block = aircraft_block(
            aircraft=cfg.aircraft, altitude_ft=cfg.altitude_ft, airspeed_kts=cfg.airspeed_kts,
            trim_n_z_g=trim.n_z_g if trim is not None else None,
            pitch_trim_norm=(trim.pitch_trim_norm if trim is not None
                             and math.isfinite(trim.pitch_trim_norm) else None),
            n_z_g=nz_after,
            stick_force_n=force, frame_cost_us=loop.flight_cost.summary_us(), link=cfg.link)
        block["counters"] = model.counters()
        rate = getattr(model, "packet_rate_hz", None)
        if rate is not None:
            block["packet_rate_hz"] = round(float(rate), 2)
        q = loop.flight_trace.command_n
        if q:
            block["dynamic_pressure_pa"] = {"min": round(min(q), 1), "max": round(max(q), 1)}
        return block

    def _summary(self, loop: FeelLoop, stats: Any, t_origin: float) -> dict[str, Any]:
        profile = self.profile
        axes: dict[str, Any] = {}
        stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
        t_end = (stop.t_s if stop is not None else math.inf) - t_origin
        for axis_cfg in profile.axes:
            rt_ = loop.axes[axis_cfg.axis]
            k_static = axis_cfg.gradient_n_per_m + axis_cfg.bob_weight_n_per_rad * axis_cfg.gearing_rad_per_m
            entry: dict[str, Any] = {
                "phase": rt_.phase.value,
                "omega_c": round(math.sqrt(k_static / axis_cfg.mass_kg), 4),
            }
            if self.step_time_s is not None and self.step_amplitude_n:
                trace = self.world.traces.get(axis_cfg.axis) if self.world else None
                ft = [t - t_origin for t in rt_.trace.time_s]
                entry.update(
                    step_summary(
                        frame_time_s=ft,
                        frame_position_m=rt_.trace.position_m,
                        loader_time_s=trace.time_s if trace else None,
                        loader_position_m=trace.position_m if trace else None,
                        t_step_s=self.step_time_s,
                        t_end_s=t_end,
                        amplitude_n=self.step_amplitude_n,
                        static_gradient_n_per_m=k_static,
                        mass_kg=axis_cfg.mass_kg,
                        legacy_order=(
                            sampled_loop_order(axis_cfg.actuator_lag_s)
                            if loop.mode is CommandMode.LEGACY else None
                        ),
                    )
                )
                design = self.designs.get(axis_cfg.axis) if loop.compensated else None
                if design is not None:
                    entry.update(self._compensated_figures(rt_, design, t_origin, t_end))
                stepped = self.pilot
                entry["case"] = ("async" if isinstance(stepped, Step) and stepped.asynchronous
                                 else "sync")
            axes[axis_cfg.axis.label] = entry
        return {
            "outcome": self.outcome,
            "log": None if self.options.log_path is None else {
                "path": str(self.options.log_path), "frames": self.log_frames,
                "failed": self.log_failure},
            "stop_signal": self._stop_signal,
            "mode": loop.feel_mode,
            "profile": profile.name,
            "period": profile.period_s,
            "clock": "simulated" if self.options.simulated_clock else "real",
            "frames": stats.frames,
            "overruns": stats.overruns,
            "missed": stats.missed,
            "wake_latency_us": {k: v for k, v in stats.wake_latency.summary_us().items()},
            "compute_us": stats.compute.summary_us(),
            "rx_errors": dict(loop.rx_errors),
            "rx_info": dict(loop.rx_info),
            "input": self.options.pilot,
            "warnings": self.warnings,
            "events": [
                {"t_s": round(e.t_s - t_origin, 6), "event": e.text, "kind": e.kind.name.lower(),
                 "axis": e.axis.label if e.axis is not None else None}
                for e in loop.events
            ],
            "events_dropped": loop.events.dropped,
            "supervision": {
                a.axis.label: {"foreign": a.foreign, "stale": a.stale, "superseded": a.superseded,
                               "recovery_attempts": a.sup.attempts}
                for a in loop.axes.values()
            },
            "axes": axes,
            "bus_load": self.budget.as_dict(),
            **({"aircraft": self._aircraft(loop, t_origin)} if self.flight is not None else {}),
        }


async def run(profile: Profile, options: RunOptions, **kwargs: Any) -> dict[str, Any]:
    """Run the daemon once (see :class:`Daemon`)."""
    return await Daemon(profile, options, **kwargs).run()


__all__ = ["Axis", "Daemon", "RunOptions", "run"]
