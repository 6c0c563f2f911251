"""``loader-rt run``: open the bus, engage, run frames, fade out, report.

With ``sim`` the virtual loader (or, for a profile with ``[loader] protocol =
"odrive"`` or ``"cia402"``, the emulated drives: :func:`loader_rt.plant.odrive_node.emulated_loader`)
runs in this process on an in-process bus: in lockstep on a simulated clock (deterministic, as fast as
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

from loader_rt.bus import Bus, open_bus, shutdown_bus
from loader_rt.config import BusConfig, Profile
from loader_rt.errors import BusClosedError, BusError, LogWriteError
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.factory import open_flight_model
from loader_rt.flight.model import FlightModel
from loader_rt.messages import Axis
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.odrive_node import emulated_loader
from loader_rt.runtime import rt, signals
from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker, SleepTicker, Ticker
from loader_rt.runtime.controller import RunController
from loader_rt.runtime.events import EventLog, LoopEvent, LoopEventKind
from loader_rt.runtime.host import HostDuties
from loader_rt.runtime.links import open_link
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.metrics import DEFAULT_CACHE_S, BusTally, LoopMetricsServer, MetricsAddress
from loader_rt.runtime.notify import Notifier
from loader_rt.runtime.report import LogRecord, RunRecord, run_report
from loader_rt.runtime.runlog import RunLog
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.sim import SimWorld
from loader_rt.runtime.startup import start_up
from loader_rt.runtime.timerfd import TimerfdTicker
from loader_rt.runtime.timerfd import available as timerfd_available
from loader_rt.runtime.timing import FrameStats
from loader_rt.runtime.wire import FrameSink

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


class Daemon:
    """One run of the feel computer (see :func:`run`)."""

    def __init__(self, profile: Profile, options: RunOptions, *,
                 say: Callable[[str], None] | None = None) -> None:
        self.profile = profile
        self.options = options
        self.say = say or (lambda text: print(f"loader-rt run: {text}", file=sys.stderr))
        self.start = start_up(profile, pilot=options.pilot, settle_s=options.settle_s,
                              switch_mode=options.switch_mode_at_s is not None,
                              allow_unstable=options.allow_unstable, flight=options.flight)
        """The budget, the guard's verdicts and designs, the pilot: before anything opens."""
        self.budget, self.warnings = self.start.budget, self.start.warnings
        self.axis_designs, self.designs = self.start.axis_designs, self.start.designs
        self.pilot: PilotForce = self.start.pilot
        self.step_time_s = self.start.step.time_s if self.start.step is not None else None
        self.notifier = Notifier()
        self.world: SimWorld | None = None
        self.peer: Callable[[], None] | None = None
        """The in-process loader's answer hook while the link's start-up waits (sim)."""
        self.loop: FeelLoop | None = None
        self.scheduler: FrameScheduler | None = None
        self._buses: list[Bus] = []
        self.flight: FlightModel | None = None
        self.stop_signals = signals.StopSignals(self.say)
        self.outcome = "completed"
        """How the run ended: ``completed`` (its duration), ``stopped`` (a stop signal),
        ``never_engaged`` (frames ran, but the loader never confirmed every axis
        running), ``bus_lost``, ``log_failed`` (see ``loader_rt.cli.run.EXIT_CODES``)."""
        self.controller = RunController(
            switch_at_s=options.switch_mode_at_s, duration_s=options.duration_s,
            fade_budget_s=profile.fade_out_s + 1.0)
        """The mode switch, the duration and the stop deadline."""
        self.events = EventLog()
        """The run's events: the loop's and the daemon's own (READY, log failure, bus lost)."""
        self.summary: dict[str, Any] | None = None
        self.record: RunRecord | None = None
        """What the run left behind (the summary is ``run_report(record)``)."""
        self.host: HostDuties | None = None
        self._tally: BusTally | None = BusTally() if options.metrics is not None else None
        self.log = RunLog(options.log_path, force=options.force_log, tally=self._tally,
                          on_failure=self._log_failed)

    # -------------------------------------------------------------- set-up

    def _open(self, config: BusConfig) -> Bus:
        bus = open_bus(config)
        self._buses.append(bus)
        return bus

    def _log_failed(self, err: LogWriteError) -> None:
        """The log cannot be written (full disk, I/O error): an event, a loud warning,
        and the loop keeps controlling; with ``log_failure = "stop"`` it fades out."""
        policy = self.options.log_failure
        self.say(f"warning: {err}: logging disabled"
                 + ("; fading out (--log-failure stop)" if policy == "stop" else
                    "; the run goes on (--log-failure stop to fade out instead)"))
        if self.loop is not None:
            self.events.add(LoopEvent(self.loop.clock.now(), LoopEventKind.LOG_FAILED, None, str(err)))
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
        from loader_rt.runtime.exporter import serve_daemon_metrics  # prometheus-client

        server = await serve_daemon_metrics(
            address, name=self.options.metrics_name or self.profile.name, profile=self.profile,
            simulated=self.options.simulated_clock, loop=lambda: self.loop,
            stats=lambda: self.scheduler.stats if self.scheduler is not None else None,
            log=lambda: self.log.writer, tally=self._tally, flight=lambda: self.flight,
            cache_s=self.options.metrics_cache_s)
        self.say(f"metrics on {server.url}")
        return server

    async def _run(self) -> dict[str, Any]:
        profile, options = self.profile, self.options
        for text in self.warnings:
            self.say(f"warning: {text}")
        self.log.open()
        try:
            if options.flight is not None:
                # trimmed (or the simulator's first packets received) before anything engages
                self.flight = await open_flight_model(options.flight, profile.period_s)
            if options.sim:
                return await self._run_sim()
            bus_cfg = profile.bus
            bus = self._open(bus_cfg)
            ticker = _ticker(options)
            return await self._run_loop(bus, ticker, sink=self.log.sink(bus_cfg.channel), wall=True,
                                        time_origin_s=time.monotonic())
        finally:
            # the record first: a dead transport often fails its shutdown too
            warning = self.log.close()
            if warning is not None:
                self.say(f"warning: {warning}")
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
        cfg = BusConfig(interface=options.sim_interface, channel=channel, fd=profile.bus.fd,
                        kwargs=(("preserve_timestamps", options.simulated_clock),))
        fc_bus = self._open(cfg)
        loader_bus = self._open(cfg)
        pilots = {a.axis: self.pilot for a in profile.axes}
        # the loader the profile's protocol names (the DBC's, the emulated ODrive or moteus)
        loader = emulated_loader(profile, loader_bus, pilot=pilots,
                                 stamped=options.simulated_clock)
        # a drive that answers SDO in this thread (CiA 402): the link's start-up lets it
        self.peer = getattr(loader, "serve", None)
        if options.simulated_clock:
            clock = SimulatedClock()
            tap = self._open(cfg)
            self.world = SimWorld(loader, clock, tap=tap,
                                  sink=self.log.sink(SIM_LOG_CHANNEL, epoch_s=time.time()),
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
                    fc_bus, _ticker(options), sink=self.log.sink(SIM_LOG_CHANNEL), wall=True,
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
        sink: FrameSink | None,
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
            events=self.events,
            link=open_link(profile, bus, now=ticker.clock.now, sink=sink,
                           wall_clock=time.time if wall else ticker.clock.now,
                           peer=self.peer),
        )
        self.loop = loop
        stop = asyncio.Event()
        control = self.controller
        if self.stop_signals.name is not None:  # a signal arrived during start-up: never engage
            control.stop(loop, ticker.clock.now())
        t_origin = time_origin_s if wall else 0.0
        self.host = host = HostDuties(
            loop, scheduler.stats, self.notifier, self.events, say=self.say,
            say_link=options.flight is not None and options.flight.link_spec is not None)

        def frame(tick: FrameTick) -> None:
            loop.frame(tick)
            if control.after_frame(loop, loop.frames, tick.deadline_s,
                                   tick.deadline_s - t_origin):
                stop.set()  # every axis stopped, or the fade-out did not finish in time
            host.after_frame(tick.deadline_s)

        def last(deadline_s: float) -> None:
            """At the deadline after the last frame: the disengage it queued, then (every
            axis disengaged) the announcement that the bus goes quiet on purpose; the
            simulated world (and its log) takes them as any frame's."""
            loop.flush()
            if loop.stopped:
                loop.announce_stopped()
            if after_publish is not None:
                after_publish(deadline_s)

        try:
            stats = await scheduler.run(frame, stop=stop, after=last)
        except BusClosedError as err:
            # the transport is gone: nothing more can be sent; the loader's own watchdog
            # takes it to its safe state. End with the record and the summary intact.
            self.outcome = "bus_lost"
            self.say(f"error: {err}")
            self.events.add(LoopEvent(ticker.clock.now(), LoopEventKind.BUS_LOST, None, str(err)))
            stats = scheduler.stats
        finally:
            self.notifier.stopping()
        if not host.ready_sent and self.outcome in ("completed", "stopped") \
                and not self.stop_signals.at_start_up:
            self.outcome = "never_engaged"
            self.say("error: never engaged: the loader did not confirm every axis running "
                     "before the run ended (no loader answering on this bus, one latched "
                     "until an operator re-arm, or a run shorter than the engagement)")
        self.record = self._record(loop, stats, t_origin)
        self.summary = run_report(self.record)
        return self.summary

    def _on_signal(self, sig: int) -> None:
        """SIGINT, SIGTERM, SIGHUP: a clean stop (fade out, DISENGAGE, summary, exit 0);
        before the loop exists the run ends before anything engages (outcome ``stopped``);
        see :class:`~loader_rt.runtime.signals.StopSignals` for the rest."""
        loop, scheduler = self.loop, self.scheduler
        running = loop is not None and scheduler is not None
        if self.stop_signals.stop(sig, ended=self.summary is not None, running=running,
                                  fade_out_s=self.profile.fade_out_s):
            self.outcome = "stopped"
            if loop is not None and scheduler is not None:
                self.controller.stop(loop, scheduler.ticker.clock.now())

    def _on_rearm(self) -> None:
        """SIGUSR1: the operator re-arm (harmless before anything is engaged)."""
        if self.loop is not None:
            self.loop.request_rearm()
        else:
            self.say("SIGUSR1 during start-up: nothing to re-arm yet")

    def _install_signals(self) -> signals.Handlers:
        """The stop and re-arm handlers (never the default action in between)."""
        return signals.take_over({**{sig: functools.partial(self._on_signal, sig)
                                     for sig in STOP_SIGNALS}, signal.SIGUSR1: self._on_rearm})

    # -------------------------------------------------------------- report

    def _record(self, loop: FeelLoop, stats: FrameStats, t_origin: float) -> RunRecord:
        """What this run leaves behind, for :func:`loader_rt.runtime.report.run_report`."""
        options = self.options
        return RunRecord(
            profile=self.profile, outcome=self.outcome, stop_signal=self.stop_signals.name,
            simulated_clock=options.simulated_clock, pilot_input=options.pilot,
            warnings=self.warnings, stats=stats, loop=loop, budget=self.budget,
            t_origin_s=t_origin, step=self.start.step,
            log=None if options.log_path is None else LogRecord(
                str(options.log_path), self.log.frames, self.log.failure),
            loader_traces=self.world.traces if self.world is not None else {},
            designs=self.designs, flight_config=options.flight, flight=self.flight)


async def run(profile: Profile, options: RunOptions, **kwargs: Any) -> dict[str, Any]:
    """Run the daemon once (see :class:`Daemon`)."""
    return await Daemon(profile, options, **kwargs).run()


__all__ = ["Axis", "Daemon", "RunOptions", "run"]
