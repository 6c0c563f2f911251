"""The feel-computer frame loop: a pipeline of typed stages, every frame.

1. **publish** (the link): the commands computed in the previous frame go out,
   with the host's broadcasts due: the DAC update at the frame instant. This is
   the paper's one-iteration delay made deterministic: the command applied during
   ``[nT, (n+1)T)`` was computed from the state sampled at ``(n-1)T``, whatever the
   compute jitter;
2. **receive** (the link, :mod:`loader_rt.runtime.link`): what arrived, bounded,
   per axis: the newest usable state, its time, a second sender, the integrity
   verdict (:mod:`loader_rt.runtime.dbc_link` for the project's DBC);
3. **evidence** (:mod:`loader_rt.runtime.evidence`): the state kept, the loader's
   word checked, freshness judged -> the supervision's ``Inputs``; then the flight
   model, if any (:mod:`loader_rt.runtime.flying`);
4. **supervise** per axis with the pure state machine
   (:func:`loader_rt.feel.supervision.supervise`);
5. **commands** (:mod:`loader_rt.runtime.commands`): the decision and the feel
   computer's output -> one ``AxisCommand`` per axis, which the link queues for the
   next frame's publish as its rate plan says (:class:`loader_rt.rates.RatePlan`).

Stages return values (notes, commands, events); the loop runs them and records
their events in the run's :class:`~loader_rt.runtime.events.EventLog`. The loop
never raises on bad traffic: malformed frames are rejected by the link and
counted. Everything it keeps per frame (traces, events) has a fixed capacity
chosen at construction.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from loader_rt.analysis.compensated import AxisDesigns
from loader_rt.bus import Bus
from loader_rt.codec import Codec
from loader_rt.config import Profile
from loader_rt.errors import ConfigError
from loader_rt.feel.computer import FeelParams
from loader_rt.feel.supervision import Law, Phase, SupervisionConfig, initial, supervise
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.model import FlightModel
from loader_rt.messages import Axis, CommandMode
from loader_rt.plant.dynamics import PlantParams, stop_force
from loader_rt.rates import RatePlan
from loader_rt.runtime.axes import AxisRuntime
from loader_rt.runtime.clock import Clock
from loader_rt.runtime.commands import CommandStage, law_table
from loader_rt.runtime.dbc_link import RX_ERROR_KINDS, RX_UNUSED_KINDS, DbcLink, FrameSink
from loader_rt.runtime.events import EventLog, LoopEvent, LoopEventKind
from loader_rt.runtime.evidence import EvidenceStage
from loader_rt.runtime.flying import FlightStage
from loader_rt.runtime.link import HostStatus, LinkNote, LoaderLink
from loader_rt.runtime.scheduler import FrameTick
from loader_rt.runtime.timing import FrameStats
from loader_rt.runtime.trace import Trace
from loader_rt.runtime.word import StateWord

_CONTROLLED = frozenset({Phase.ENGAGING, Phase.RUNNING, Phase.SAFE, Phase.LATCHED,
                         Phase.STOPPING})
"""Phases in which the loop is in control of an axis's safety (the systemd watchdog)."""


class FeelLoop:
    """The frame function of the daemon (``FrameScheduler.run(loop.frame)``).

    Parameters
    ----------
    profile
        The validated configuration (axes, period, loader, mode, supervision).
    bus
        An open python-can bus (from :func:`loader_rt.bus.open_bus`), for the default
        link (the project's DBC, :class:`~loader_rt.runtime.dbc_link.DbcLink`).
    clock
        The scheduler's clock (monotonic, or simulated).
    stats
        The scheduler's :class:`FrameStats`, published in the host's broadcasts.
    after_publish
        Called with the frame deadline right after the commands went out
        (the simulated world runs the loader sample at that instant here).
    sink
        Receives every frame sent and received, for logging or monitoring.
    rearm_after_s, rearm_attempts
        Healthy time before an automatic recovery attempt and how many attempts
        (override the profile's ``supervision.recover_hold_s`` and
        ``rearm_attempts``; 0 attempts: only :meth:`request_rearm` recovers).
    wall_clock
        The clock the bus stamps frames with (``time.time`` on real buses; the
        simulated clock on a lockstep bus that keeps the senders' stamps): a
        state's age is measured from its stamp, and sent frames are stamped with
        it. None: no stamps (age from arrival, sent frames stamped with ``clock``).
    trace_capacity
        Frames of per-axis trace kept for the run summary (0: none).
    flight, flight_config
        A flight model (``loader_rt.flight``) and its configuration, stepped once per
        frame right after the receive (:mod:`loader_rt.runtime.flying`).
    compensated_designs
        The stability guard's compensated designs per axis
        (``guard.compensated_designs``): the law tables are built from them, so the
        designs are made once at start-up. None: the loop designs them itself.
    events
        The run's event log (default: one of ``event_capacity`` events of its own).
    link
        The loader link (default: the project's DBC on ``bus`` with ``codec``).
    """

    def __init__(
        self,
        profile: Profile,
        bus: Bus | None,
        *,
        clock: Clock,
        codec: Codec | None = None,
        stats: FrameStats | None = None,
        after_publish: Callable[[float], None] | None = None,
        sink: FrameSink | None = None,
        rearm_after_s: float | None = None,
        rearm_attempts: int | None = None,
        blend_s: float | None = None,
        wall_clock: Callable[[], float] | None = None,
        trace_capacity: int = 0,
        event_capacity: int = 10_000,
        flight: FlightModel | None = None,
        flight_config: FlightConfig | None = None,
        compensated_designs: Mapping[Axis, AxisDesigns] | None = None,
        events: EventLog | None = None,
        link: LoaderLink | None = None,
    ) -> None:
        self.profile = profile
        self._designs = dict(compensated_designs or {})
        self.clock = clock
        self.codec = codec or Codec()
        self.stats = stats or FrameStats()
        self.after_publish = after_publish
        self.mode = profile.mode
        self.compensated = profile.compensated
        self.period_s = profile.period_s
        self.plan = RatePlan.from_profile(profile, self.codec.contract)  # ConfigError
        self.state_period_s = self.plan.state_period_s
        """The period at which this loop consumes LoaderState (announced in FeelConfig)."""
        cfg = SupervisionConfig.from_profile(profile)
        if rearm_after_s is not None:
            cfg = dataclasses.replace(cfg, recover_hold_s=rearm_after_s)
        if rearm_attempts is not None:
            cfg = dataclasses.replace(cfg, rearm_attempts=rearm_attempts)
        self.supervision = cfg
        if link is None:
            if bus is None:
                raise ValueError("FeelLoop needs a bus or a link")
            link = DbcLink(bus, self.codec, self.plan, [a.axis for a in profile.axes],
                           max_rx=profile.supervision.max_rx_frames_per_frame,
                           failure_limit=cfg.state_e2e_failure_limit,
                           break_limit=cfg.sequence_break_limit,
                           state_timeout_s=profile.state_timeout_s, now=clock.now,
                           wall_clock=wall_clock, sink=sink)
        self.link = link
        self.bus = bus
        self.axes = {
            a.axis: AxisRuntime(a.axis, FeelParams.from_axis(a, profile.period_s),
                                initial(profile.mode), _word(a, profile, self.plan),
                                link.axes[a.axis], trace=Trace(trace_capacity))
            for a in profile.axes
        }
        if self.compensated:
            for a in profile.axes:
                self.axes[a.axis].render.laws = law_table(a, self._designs.get(a.axis), self.period_s)  # StabilityError if refused
        self.evidence = EvidenceStage(profile, self.state_period_s)
        self.commands = CommandStage(
            profile, blend_s=profile.loader.fade_in_s if blend_s is None else blend_s)
        self.flight: FlightStage | None = None
        if flight is not None:
            if self.compensated:
                raise ConfigError("the compensated law with a flight model is not supported yet "
                                  "(its bob-weight feed-forward is the algebraic one): use "
                                  "--mode legacy or gradient with --aircraft/--flight")
            self.flight = FlightStage(flight, flight_config,
                                      {ax: rt.params for ax, rt in self.axes.items()},
                                      profile.period_s, trace_capacity=trace_capacity)
        self._no_flight_trace = Trace(0)
        self._loaded = frozenset(self.axes)
        self.events = events if events is not None else EventLog(event_capacity)
        self.frames = 0
        self._stopping = False
        self._rearm_requested = False
        self._mode_request: CommandMode | None = None
        self._law_request = self.compensated

    # ------------------------------------------------------------------ requests

    def request_stop(self) -> None:
        """Begin the shutdown: fade the rendered force out over ``fade_out_s``, then disengage."""
        if not self._stopping:
            self._stopping = True
            self._event(LoopEventKind.STOP_REQUESTED)

    def request_mode(self, mode: CommandMode, *, compensated: bool = False) -> None:
        """Switch legacy/compensated/gradient at the next frame, bumplessly."""
        if compensated and mode is not CommandMode.LEGACY:
            raise ValueError("the compensated law streams legacy force commands")
        if mode is CommandMode.LEGACY and self.plan.state_frames > 1:
            raise ConfigError(
                f"legacy force commands need a loader state every frame; the loader reports "
                f"every {self.state_period_s * 1e3:g} ms (loader.state_period_s): stay in "
                "gradient mode or configure loader.state_period_s = 0")
        if compensated and not self.compensated:
            for a in self.profile.axes:
                if self.axes[a.axis].render.laws is None:
                    self.axes[a.axis].render.laws = law_table(a, self._designs.get(a.axis), self.period_s)
        self._mode_request = mode
        self._law_request = compensated

    def request_rearm(self) -> None:
        """Operator re-arm at the next frame (harmless before anything is engaged)."""
        self._rearm_requested = True

    # ------------------------------------------------------------------ views

    @property
    def feel_mode(self) -> str:
        """``legacy``, ``gradient`` or ``compensated``."""
        return "compensated" if self.compensated else self.mode.name.lower()

    @property
    def stopped(self) -> bool:
        """True once every axis has faded out and been disengaged."""
        return self._all_in(Phase.STOPPED)

    @property
    def confirmed(self) -> bool:
        """True while every axis runs with the loader confirming it (READY/WATCHDOG)."""
        return self._all_in(Phase.RUNNING)

    @property
    def in_control(self) -> bool:
        """True while every axis is in a phase the loop controls (engaging, running, the
        safe law, latched, stopping): the systemd watchdog's condition, with frames on
        time. WAITING (nothing engaged yet) and STOPPED are not."""
        for rt in self.axes.values():  # noqa: SIM110 (every frame: no generator)
            if rt.sup.phase not in _CONTROLLED:
                return False
        return True

    def _all_in(self, phase: Phase) -> bool:
        for rt in self.axes.values():  # noqa: SIM110 (every frame: no generator)
            if rt.sup.phase is not phase:
                return False
        return True

    @property
    def rx_errors(self) -> Counter[str]:
        """Rejected frames by kind, frames from second senders, stale states, floods."""
        return self.link.rx_errors

    @property
    def rx_info(self) -> Counter[str]:
        """Valid frames not used (``syncing``, ``superseded``)."""
        return self.link.rx_info

    @property
    def tx_failures(self) -> int:
        """Frames that could not be sent (``tx_fail_frames``: in a row, now)."""
        return self.link.tx_failures

    tx_fail_frames = property(lambda self: self.link.tx_fail_frames)

    @property
    def flight_trace(self) -> Trace:
        """Per frame: time, n_z [g], dynamic pressure [Pa] (empty without a flight model)."""
        return self.flight.trace if self.flight is not None else self._no_flight_trace

    # ------------------------------------------------------------------ the frame

    def frame(self, tick: FrameTick) -> None:
        """One feel-computer frame (see the module docstring for the stages)."""
        link = self.link
        self._notes(link.publish(self._status(tick.index)))
        if self.after_publish is not None:
            self.after_publish(tick.deadline_s)
        now = self.clock.now()
        self._notes(link.receive(now), now)
        failing = bool(link.tx_fail_frames)
        evidence = self.evidence
        for rt in self.axes.values():
            evidence.take(rt, now, tx_failing=failing)
        if self.flight is not None:
            self._fly(now)
        mode, law_switch = self._take_mode_request()
        tx_ok = link.tx_fail_frames < self.supervision.send_failure_limit
        cfg, stopping, rearm = self.supervision, self._stopping, self._rearm_requested
        commands, compensated = self.commands, self.compensated
        for rt in self.axes.values():
            inputs = evidence.inputs(rt, now, tx_ok=tx_ok, stop=stopping, rearm=rearm, mode=mode)
            rt.sup, decision = supervise(cfg, rt.sup, inputs)
            if law_switch and decision.law is Law.FEEL:
                decision = dataclasses.replace(decision, blend=True)
            for ev in decision.events:
                self.events.add(LoopEvent(now, ev.kind, rt.axis, ev.detail))
            cmd = commands.command(rt.render, rt, decision, rt.sup.phase, now,
                                   compensated=compensated)
            rendered = commands.rendered(rt.render, rt, cmd, link.command(self.frames, cmd))
            if rendered is not None:
                st = rt.state
                rt.trace.add(now, st.position_m if st else 0.0, rendered)
        self._rearm_requested = False
        self.frames += 1

    def _take_mode_request(self) -> tuple[CommandMode | None, bool]:
        """The mode requested for this frame and whether the force law switches with it."""
        mode = self._mode_request
        self._mode_request = None
        if mode is None:
            return None, False
        law_switch = self._law_request is not self.compensated
        if law_switch:
            self._event(LoopEventKind.LAW_SWITCH, f"{self.feel_mode} -> " + (
                "compensated" if self._law_request else mode.name.lower()) + " (bumpless)")
            self.compensated = self._law_request
        self.mode = mode
        return mode, law_switch

    def _fly(self, now: float) -> None:
        assert self.flight is not None
        conditions, events = self.flight.step(
            now, ((rt.axis, rt.state) for rt in self.axes.values()))
        for ev in events:
            self.events.add(ev)
        for ax, cond in conditions.items():
            self.axes[ax].condition = cond

    def _status(self, tick_index: int) -> HostStatus:
        # (frame, tick_index, period_s, mode, axes, state_period_s, stats)
        return HostStatus(self.frames, tick_index, self.period_s, self.mode, self._loaded,
                          self.state_period_s, self.stats)

    def flush(self) -> None:
        """Send every queued frame now (also called once after the last frame, so the
        final disengage goes out before the bus closes). A transport that is gone
        (``BusClosedError``) ends the run: it propagates to the daemon."""
        self._notes(self.link.flush())

    def announce_stopped(self) -> None:
        """Send the shutdown announcement (FeelConfig ``Stopped = 1``) now: after the
        last frame of a clean stop, so a monitor knows the silence that follows is meant."""
        self._notes(self.link.announce_stopped(self._status(self.frames)))

    # ------------------------------------------------------------------ helpers

    def _notes(self, notes: Sequence[LinkNote], now: float | None = None) -> None:
        if notes:
            t = self.clock.now() if now is None else now
            for note in notes:
                self.events.add(LoopEvent(t, note.kind, None, note.detail))

    def _event(self, kind: LoopEventKind, detail: str = "") -> None:
        self.events.add(LoopEvent(self.clock.now(), kind, None, detail))

    def phases(self) -> dict[str, str]:
        return {rt.axis.label: rt.phase.value for rt in self.axes.values()}

    def snapshot(self) -> dict[str, Any]:
        """Live counters for STATUS= lines and the summary."""
        return {"frames": self.frames, "phases": self.phases(),
                "rx_errors": dict(self.rx_errors), "mode": self.feel_mode}


def _word(axis: Any, profile: Profile, plan: RatePlan) -> StateWord:
    """The state checks of ``axis`` (the force check where the loader's law is plain)."""
    params = PlantParams.from_config(axis, profile.loader)
    plain = axis.dead_band_m == 0.0 and not math.isfinite(axis.slew_limit_n_per_s)
    return StateWord(plan.state_period_s, plan.state_sent_s,
                     lambda x: stop_force(params, x), check_force=plain,
                     frame_period_s=profile.period_s)


__all__ = ["RX_ERROR_KINDS", "RX_UNUSED_KINDS", "AxisRuntime", "EventLog", "FeelLoop",
           "LoopEvent", "LoopEventKind", "Phase", "Trace"]
