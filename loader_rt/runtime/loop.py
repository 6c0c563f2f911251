"""The feel-computer frame loop: CAN in, supervision, feel computer, CAN out, every frame.

Each frame, in this order:

1. **publish** the commands computed in the previous frame: the DAC update at
   the frame instant. This is the paper's one-iteration delay made
   deterministic: the command applied during ``[nT, (n+1)T)`` was computed
   from the state sampled at ``(n-1)T``, whatever the compute jitter;
2. **gather** the evidence: at most ``max_rx_frames_per_frame`` frames are
   read (flood control); each ``LoaderState`` goes through the codec's E2E
   Profile 1 receiver of its id, states older than the state timeout (by the
   bus's reception stamp, where it has one) are dropped as stale, and only
   the newest usable state of each axis is kept (the rest of a backlog is
   counted as superseded). A frame on an id only this node transmits is a
   second sender;
3. **decide** per axis with the pure supervision state machine
   (:func:`loader_rt.feel.supervision.supervise`), then **compute** the
   commands the decision asks for (feel law, safe law or none; fade gain;
   control requests; a blend from the force being rendered where the law
   changes) and queue them for the next frame's publish.

Rates (the bus budget, ``dbc/control_loader.dbc``): states arrive every
``loader.state_period_s`` (``max(T, S)`` is announced in ``FeelConfig``); a state
id's P01 receive cycle is its state period, so ``no_new_data`` is called only after
a whole state period without a frame (no NONEWDATA-driven re-synchronisation when
states come every few frames). ``GradientCmd`` goes out when its encoding changes,
at most every ``gradient_min_period_s``, at least every ``gradient_refresh_s`` (the
DBC cycle time, the loader's watchdog feed), and at once for a new law or a blend.

The loop never raises on bad traffic: malformed frames are rejected by the
codec and counted. Everything it keeps per frame (traces, events) has a
fixed capacity chosen at construction.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from array import array
from collections import Counter, deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from loader_rt.analysis.compensated import AxisDesigns
from loader_rt.bus import Bus, make_frame, recv_frame, send_frame
from loader_rt.codec import E2E_FAILURE_KINDS, Codec
from loader_rt.config import AxisConfig, Profile, frames_every, state_frames, state_period_s
from loader_rt.errors import BusReceiveError, BusSendError, ConfigError
from loader_rt.feel import compensated as comp
from loader_rt.feel.computer import FeelOutput, FeelParams, FeelState, FlightCondition, step
from loader_rt.feel.supervision import (
    AxisSupervision,
    Decision,
    EventKind,
    Evidence,
    Inputs,
    Law,
    Phase,
    SupervisionConfig,
    initial,
    supervise,
)
from loader_rt.flight.bobweight import BobState, initial_bob_state
from loader_rt.flight.config import BobWeightMode, FlightConfig
from loader_rt.flight.feel_input import StaticFeel, flight_feel
from loader_rt.flight.link import LinkEventKind
from loader_rt.flight.model import ControlInput, Controls, FlightModel, FlightState
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)
from loader_rt.plant.dynamics import PlantParams, stop_force
from loader_rt.runtime.clock import Clock
from loader_rt.runtime.scheduler import FrameTick
from loader_rt.runtime.timing import FrameStats, LatencyHistogram
from loader_rt.runtime.word import StateWord
from loader_rt.transition import ramp_step_n, transition_rate_n_per_s

_TX_KINDS = (ForceCommand, GradientCommand, CentreCommand, ControlCommand)
_TOTAL = BobWeightMode.TOTAL

SEQUENCE_WINDOW_S = 1.0
"""``sequence_break_limit`` breaks of a state id's alive-counter sequence within this
window make its E2E verdict bad, even with good frames in between (a genuine loader
loses a frame now and then; a replay or a second sender breaks the sequence every
frame)."""


class LoopEventKind(enum.Enum):
    """Events of the loop and the daemon that are not one axis's supervision."""

    STOP_REQUESTED = "stop requested: fading out"
    FOREIGN_TIMING = "second sender on a feel-computer broadcast (FeelTiming, FeelConfig)"
    RX_FLOOD = "receive budget exhausted: frames left for the next frame"
    READY = "engaged: READY"
    SEND_FAILED = "CAN send failed"
    LOG_FAILED = "log write failed: logging disabled"
    BUS_LOST = "CAN bus lost"
    SIGNAL = "signal"
    LAW_SWITCH = "force law switch"


RX_ERROR_KINDS = ("foreign", "stale", "flood_deferred", "error_frame", "remote_frame",
                  "recv_failed")
"""Keys of :attr:`FeelLoop.rx_errors` besides the codec's ``REJECT_KINDS`` (the metrics
export each from zero)."""

RX_UNUSED_KINDS = ("syncing", "superseded")
"""Keys of :attr:`FeelLoop.rx_info`: valid frames not used."""


@dataclass(frozen=True, slots=True)
class LoopEvent:
    """One event, stamped with the loop's clock (typed; text is for the view)."""

    t_s: float
    kind: EventKind | LoopEventKind | LinkEventKind
    axis: Axis | None = None
    detail: str = ""

    @property
    def text(self) -> str:
        body = f"{self.kind.value}: {self.detail}" if self.detail else self.kind.value
        return f"{self.axis.label}: {body}" if self.axis is not None else body


class EventLog:
    """The newest ``capacity`` events; older ones are dropped and counted."""

    def __init__(self, capacity: int = 10_000) -> None:
        self._events: deque[LoopEvent] = deque(maxlen=capacity)
        self.dropped = 0

    def add(self, event: LoopEvent) -> None:
        if len(self._events) == self._events.maxlen:
            self.dropped += 1
        self._events.append(event)

    def __iter__(self) -> Iterator[LoopEvent]:
        return iter(self._events)

    def __len__(self) -> int:
        return len(self._events)

    def kinds(self) -> list[EventKind | LoopEventKind | LinkEventKind]:
        return [e.kind for e in self._events]

    def first(self, kind: EventKind | LoopEventKind | LinkEventKind) -> LoopEvent | None:
        return next((e for e in self._events if e.kind is kind), None)


class Trace:
    """Per-frame samples of one axis for the run summary: the first ``capacity`` frames.

    ``capacity = 0`` keeps nothing (the real daemon, whose summary needs no trace).
    Three preallocated ``array('d')`` rows (8 bytes a value; a store is a plain
    item assignment, several times cheaper than a numpy element's). A head window,
    not a ring: the step response the summary identifies is at the start of a run,
    so a run longer than the window keeps it and counts the frames after it in
    :attr:`dropped`.
    """

    __slots__ = ("_n", "_rows", "capacity", "dropped")

    def __init__(self, capacity: int = 0) -> None:
        self.capacity = capacity
        self._rows = tuple(array("d", bytes(8 * capacity)) for _ in range(3))
        self._n = 0
        self.dropped = 0

    def add(self, t: float, x: float, f: float) -> None:
        i = self._n
        if i < self.capacity:
            rt, rx, rf = self._rows
            rt[i] = t
            rx[i] = x
            rf[i] = f
            self._n = i + 1
        elif self.capacity:
            self.dropped += 1

    def _ordered(self, row: int) -> list[float]:
        return self._rows[row][:self._n].tolist()

    @property
    def time_s(self) -> list[float]:
        return self._ordered(0)

    @property
    def position_m(self) -> list[float]:
        return self._ordered(1)

    @property
    def command_n(self) -> list[float]:
        return self._ordered(2)


@dataclass(slots=True)
class AxisRuntime:
    """Everything the loop tracks for one axis."""

    axis: Axis
    params: FeelParams
    sup: AxisSupervision
    word: StateWord
    """The checks of the loader's state stream (``loader_rt.runtime.word``)."""
    feel: FeelState = field(default_factory=FeelState)
    state: LoaderState | None = None
    """The newest usable loader state."""
    state_time_s: float | None = None
    """When it was received (loop clock, corrected by the bus stamp's age)."""
    consecutive_errors: int = 0
    blend_offset_n: float = 0.0
    blend_rate_n_per_s: float = 0.0
    last_output: FeelOutput | None = None
    sent: tuple[float, float, float] | None = None
    """What the loader renders now: (K, b, F) of the last command; K = b = 0 for a force."""
    sent_laws: deque[tuple[float, float, float]] = field(
        default_factory=lambda: deque(maxlen=3))
    """The last three laws sent (the force check allows for a state a frame or two old)."""
    transition_s: float = -math.inf
    """When the law last changed by a transition (blend, mode switch, engage)."""
    last_rendered_n: float = 0.0
    trace: Trace = field(default_factory=Trace)
    foreign: int = 0
    stale: int = 0
    superseded: int = 0
    breaks: deque[float] = field(default_factory=deque)
    """Times of the latest sequence breaks (WRONGSEQUENCE) on the state id."""
    laws: comp.LawTable | None = None
    """Compensated mode: the designs for every local gradient (made at start-up)."""
    comp_state: comp.CompensatedState | None = None
    """Compensated mode: the law's history (None: seed it at the next frame)."""
    applied_n: float = 0.0
    """The force command queued last: the force applied during the next frame."""
    condition: FlightCondition | None = None
    """This frame's flight condition (with a flight model)."""
    bob_memory: BobState | None = None
    gradient_sent: tuple[float, float, float] | None = None
    """Gradient mode: the quantised (K, b, F_ff) of the last GradientCmd sent (None:
    the next one goes out at once)."""
    gradient_law: Law | None = None
    """The law of the last GradientCmd sent (a change of law is sent at once)."""
    gradient_raw: tuple[float, float, float] | None = None
    gradient_q: tuple[float, float, float] | None = None
    """The last (K, b, F_ff) quantised and its encoding (to skip quantising it again)."""
    frames_since_gradient: int = 0
    """Frames since the last GradientCmd."""
    gradient_sends: int = 0
    gradient_skipped: int = 0
    """Frames whose GradientCmd was not sent (unchanged, or held by the minimum period)."""

    @property
    def phase(self) -> Phase:
        return self.sup.phase

    @property
    def gain(self) -> float:
        return self.sup.gain


_CONTROLLED = frozenset({Phase.ENGAGING, Phase.RUNNING, Phase.SAFE, Phase.LATCHED,
                         Phase.STOPPING})
"""Phases in which the loop is in control of an axis's safety (the systemd watchdog)."""

FrameSink = Callable[[int, bytes, float, bool], None]
"""``(arbitration_id, data, timestamp_s, is_rx)``: a log writer or monitor tap."""


class FeelLoop:
    """The frame function of the daemon (``FrameScheduler.run(loop.frame)``).

    Parameters
    ----------
    profile
        The validated configuration (axes, period, loader, mode, supervision).
    bus
        An open python-can bus (from :func:`loader_rt.bus.open_bus`).
    clock
        The scheduler's clock (monotonic, or simulated).
    stats
        The scheduler's :class:`FrameStats`, published on the timing frame.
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
        A flight model (``loader_rt.flight``) and its configuration: stepped once per
        frame right after the read, with every axis's sampled ``x[n]``, ``x'[n]``; its
        state (q-feel gradient, bob weight from its ``n_z``) goes into the commands
        computed this frame, published at ``t_{n+1}`` (see ``loader_rt.flight.model``).
    compensated_designs
        The stability guard's compensated designs per axis
        (``guard.compensated_designs``): the law tables are built from them, so the
        designs are made once at start-up. None: the loop designs them itself.
    """

    def __init__(
        self,
        profile: Profile,
        bus: Bus,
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
    ) -> None:
        self.profile = profile
        self._designs = dict(compensated_designs or {})
        """The guard's compensated designs per axis (made once at start-up), if given."""
        self.bus = bus
        self.clock = clock
        self.codec = codec or Codec()
        self.stats = stats or FrameStats()
        self.after_publish = after_publish
        self.sink = sink
        self.blend_s = profile.loader.fade_in_s if blend_s is None else blend_s
        """A take-over or blend lasts at least this (``loader.fade_in_s``)."""
        self.mode = profile.mode
        self.compensated = profile.compensated
        self.period_s = profile.period_s
        cfg = SupervisionConfig.from_profile(profile)
        if rearm_after_s is not None:
            cfg = dataclasses.replace(cfg, recover_hold_s=rearm_after_s)
        if rearm_attempts is not None:
            cfg = dataclasses.replace(cfg, rearm_attempts=rearm_attempts)
        self.supervision = cfg
        self.axes = {
            a.axis: AxisRuntime(a.axis, FeelParams.from_axis(a, profile.period_s),
                                initial(profile.mode), _word(a, profile),
                                trace=Trace(trace_capacity))
            for a in profile.axes
        }
        if self.compensated:
            for a in profile.axes:
                self.axes[a.axis].laws = self._law_table(a)  # StabilityError if refused
        self.flight = flight
        self.flight_config = flight_config
        self.flight_state: FlightState | None = flight.state if flight is not None else None
        self.flight_trace = Trace(trace_capacity if flight is not None else 0)
        self.flight_cost = LatencyHistogram()
        """Wall time of the flight model's step per frame."""
        """Per frame: time, n_z [g], dynamic pressure [Pa] (for the summary and plots)."""
        if flight is not None:
            if self.compensated:
                raise ConfigError("the compensated law with a flight model is not supported yet "
                                  "(its bob-weight feed-forward is the algebraic one): use "
                                  "--mode legacy or gradient with --aircraft/--flight")
            for rt in self.axes.values():
                rt.bob_memory = initial_bob_state(flight.state.n_z_g)
        self.rx_errors: Counter[str] = Counter()
        """Rejected frames by kind, frames from second senders, stale states, floods."""
        self.rx_info: Counter[str] = Counter()
        """Valid frames not used: ``syncing`` (E2E re-synchronisation), ``superseded``
        (a newer state of the same axis arrived in the same frame)."""
        self.events = EventLog(event_capacity)
        self.frames = 0
        self.frames_since_switch: int | None = None
        self.tx_failures = 0
        """Frames that could not be sent."""
        self.tx_fail_frames = 0
        """Consecutive frames in which a send failed."""
        self._wall_clock = wall_clock
        self._pending: list[tuple[int, bytes]] = []
        self._stopping = False
        self._rearm_requested = False
        self._mode_request: CommandMode | None = None
        self._law_request = self.compensated
        self._max_rx = profile.supervision.max_rx_frames_per_frame
        self._flooded = False
        self._state_ids = {self.codec.frame_id(LoaderState, ax): ax for ax in self.axes}
        # ids only this node transmits: a frame received on one is a second sender
        self._own_ids: dict[int, Axis | None] = {self.codec.frame_id(FeelTiming): None,
                                                 self.codec.frame_id(FeelConfig): None}
        for ax in Axis:
            for kind in _TX_KINDS:
                self._own_ids[self.codec.frame_id(kind, ax)] = ax
        self._timing_every = self._decimation(FeelTiming, None)
        # the frame-rate announcement for monitors: in the first frame, then every 1 s
        self._config_every = self._decimation(FeelConfig, None)
        self._centre_every = {ax: self._decimation(CentreCommand, ax) for ax in self.axes}
        self._control_every = {ax: self._decimation(ControlCommand, ax) for ax in self.axes}
        # the bus budget: LoaderState every state_frames frames (1: every frame), and
        # GradientCmd on change (one LSB of its encoding) with a bounded refresh
        self.state_period_s = max(self.period_s, state_period_s(profile))
        """The period at which this loop consumes LoaderState (announced in FeelConfig)."""
        self._state_frames = state_frames(profile)
        self._missing = dict.fromkeys(self._state_ids, 0)
        self._refresh_frames = frames_every(profile.gradient_refresh_s, self.period_s)
        self._min_frames = frames_every(profile.gradient_min_period_s or self.period_s,
                                        self.period_s)
        refresh_s = self._refresh_frames * self.period_s
        contract_s = self._decimation(GradientCommand, next(iter(self.axes))) * self.period_s
        if refresh_s > contract_s + 1e-9:
            raise ConfigError(
                f"gradient_refresh_s {profile.gradient_refresh_s:g} s sends GradientCmd every "
                f"{refresh_s * 1e3:g} ms, slower than the DBC's cycle time allows "
                f"({contract_s * 1e3:g} ms at this frame period): a monitor would judge it late")
        self._quant = {ax: (self.codec.quantiser(GradientCommand, "gradient_n_per_m", ax),
                            self.codec.quantiser(GradientCommand, "damping_n_s_per_m", ax),
                            self.codec.quantiser(GradientCommand, "offset_force_n", ax))
                       for ax in self.axes}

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
        if mode is CommandMode.LEGACY and self._state_frames > 1:
            raise ConfigError(
                f"legacy force commands need a loader state every frame; the loader reports "
                f"every {self.state_period_s * 1e3:g} ms (loader.state_period_s): stay in "
                "gradient mode or configure loader.state_period_s = 0")
        if compensated and not self.compensated:
            for a in self.profile.axes:
                if self.axes[a.axis].laws is None:
                    self.axes[a.axis].laws = self._law_table(a)
        self._mode_request = mode
        self._law_request = compensated

    def _law_table(self, axis: AxisConfig) -> comp.LawTable:
        """The compensated law table of ``axis``: the guard's designs when given, else
        designed here (the same designs, :func:`loader_rt.analysis.compensated.design_axis`)."""
        designs = self._designs.get(axis.axis)
        if designs is not None:
            return comp.LawTable.from_designs(designs)
        return comp.LawTable.for_axis(axis, self.period_s)

    @property
    def feel_mode(self) -> str:
        """``legacy``, ``gradient`` or ``compensated``."""
        return "compensated" if self.compensated else self.mode.name.lower()

    def request_rearm(self) -> None:
        """Operator re-arm at the next frame (harmless before anything is engaged)."""
        self._rearm_requested = True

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

    # ------------------------------------------------------------------ the frame

    def frame(self, tick: FrameTick) -> None:
        """One feel-computer frame (see the module docstring for the order)."""
        self._publish(tick)
        if self.after_publish is not None:
            self.after_publish(tick.deadline_s)
        now = self.clock.now()
        foreign = self._read(now)
        if self.flight is not None:
            self._fly(now)
        mode = self._mode_request
        self._mode_request = None
        law_switch = False
        if mode is not None:
            law_switch = self._law_request is not self.compensated
            if law_switch:
                self._event(LoopEventKind.LAW_SWITCH, f"{self.feel_mode} -> " + (
                    "compensated" if self._law_request else mode.name.lower()) + " (bumpless)")
                self.compensated = self._law_request
            self.mode = mode
        fresh_s = self.profile.state_timeout_s + 1e-12  # the oldest state still fresh
        state_limit = self.supervision.state_e2e_failure_limit
        cfg, stopping, rearm = self.supervision, self._stopping, self._rearm_requested
        tx_ok = self.tx_fail_frames < cfg.send_failure_limit
        for rt in self.axes.values():
            state_time = rt.state_time_s
            if state_time is None:
                evidence, age = Evidence.ABSENT, None
            else:
                age = now - state_time
                evidence = Evidence.FRESH if age <= fresh_s else Evidence.STALE
            # a replayed block or a second sender passes P01 in runs between breaks of
            # the sequence: sequence_break_limit breaks within SEQUENCE_WINDOW_S are a fault
            br, errors = rt.breaks, rt.consecutive_errors
            breaks = len(br) >= cfg.sequence_break_limit and now - br[0] <= SEQUENCE_WINDOW_S
            check, check_detail = rt.word.verdict
            inputs = Inputs(
                now_s=now, evidence=evidence, loader=rt.state,
                e2e_ok=errors < state_limit and not breaks, tx_ok=tx_ok, foreign=rt.axis in foreign,
                stop=stopping, rearm=rearm, mode=mode, state_age_s=age,
                e2e_failures=len(br) if breaks else errors, check=check,
                check_detail=check_detail,
            )
            rt.sup, decision = supervise(cfg, rt.sup, inputs)
            if law_switch and decision.law is Law.FEEL:
                decision = dataclasses.replace(decision, blend=True)
            for ev in decision.events:
                self.events.add(LoopEvent(now, ev.kind, rt.axis, ev.detail))
            self._command(rt, decision, now)
        self._rearm_requested = False
        self.frames += 1

    def _feel_config(self, *, stopped: bool = False) -> FeelConfig:
        on = {a: a in self.axes for a in Axis}
        return FeelConfig(frame_period_s=self.period_s, mode=self.mode, pitch=on[Axis.PITCH],
                          roll=on[Axis.ROLL], yaw=on[Axis.YAW],
                          state_period_s=self.state_period_s, stopped=stopped)

    def announce_stopped(self) -> None:
        """Send the shutdown announcement (FeelConfig ``Stopped = 1``) now: after the
        last frame of a clean stop, so a monitor knows the silence that follows is meant."""
        self._queue(self._feel_config(stopped=True))
        self.flush()

    def _publish(self, tick: FrameTick) -> None:
        if self.frames % self._config_every == 0:
            self._queue(self._feel_config())
        if self.frames % self._timing_every == 0:
            st = self.stats
            self._queue(
                FeelTiming(
                    frame_counter=tick.index,
                    wake_latency_us=st.last_wake_latency_s * 1e6,
                    compute_us=st.last_compute_s * 1e6,
                    overruns=st.overruns,
                    missed=st.missed,
                )
            )
        self.flush()

    def flush(self) -> None:
        """Send every queued frame now (also called once after the last frame, so
        the final disengage goes out before the bus closes).

        A frame that cannot be sent (``BusSendError``: a full transmit queue) is
        dropped and counted; ``send_failure_limit`` frames in a row with a failed send
        put every axis on the safe law. A transport that is gone
        (``BusClosedError``) ends the run: it propagates to the daemon.
        """
        if not self._pending:
            self.tx_fail_frames = 0  # a frame with nothing to send has no failed send
            return
        stamp = self._wall_clock() if self._wall_clock is not None else self.clock.now()
        failed = False
        for arb_id, data in self._pending:
            try:
                send_frame(self.bus, make_frame(arb_id, data, timestamp=stamp))
            except BusSendError as err:
                self.tx_failures += 1
                if not failed and self.tx_fail_frames == 0:  # once per run of failures
                    self._event(LoopEventKind.SEND_FAILED, str(err))
                failed = True
                continue
            if self.sink is not None:
                self.sink(arb_id, data, stamp, False)
        self._pending.clear()
        self.tx_fail_frames = self.tx_fail_frames + 1 if failed else 0

    def _read(self, now: float) -> set[Axis]:
        """Drain the bus (bounded), keep the newest usable state per axis.

        Returns the axes that saw a frame from a second sender this frame.
        """
        foreign: set[Axis] = set()
        seen: set[int] = set()
        newest: dict[Axis, tuple[LoaderState, float]] = {}
        codec, bus, sink = self.codec, self.bus, self.sink
        wall = self._wall_clock() if self._wall_clock is not None else None
        timeout = self.profile.state_timeout_s
        n = 0
        while n < self._max_rx:
            try:
                frame = recv_frame(bus, 0.0)
            except BusReceiveError:
                self.rx_errors["recv_failed"] += 1
                break
            if frame is None:
                break
            n += 1
            if frame.is_error_frame:
                self.rx_errors["error_frame"] += 1
                continue
            if frame.is_remote_frame:
                self.rx_errors["remote_frame"] += 1
                continue
            arb_id, data = frame.arbitration_id, bytes(frame.data)
            state_axis = self._state_ids.get(arb_id) if not frame.is_extended_id else None
            if state_axis is not None:  # every frame on a state id counts for its rate
                stamped = wall is not None and frame.timestamp > 0.0
                self.axes[state_axis].word.frame(frame.timestamp if stamped else now)
            if sink is not None:
                # real buses stamp frames on arrival (python-can timestamps, wall clock)
                sink(arb_id, data, frame.timestamp if wall is not None else now, True)
            if arb_id in self._own_ids and not frame.is_extended_id:
                self.rx_errors["foreign"] += 1
                owner = self._own_ids[arb_id]
                if owner is None:
                    self._event(LoopEventKind.FOREIGN_TIMING, f"0x{arb_id:x}")
                elif owner in self.axes:
                    foreign.add(owner)
                    self.axes[owner].foreign += 1
                continue
            rec = codec.receive(arb_id, data, is_extended_id=frame.is_extended_id)
            axis = self._state_ids.get(arb_id) if not frame.is_extended_id else None
            if axis is not None and rec.status is not None:
                seen.add(arb_id)  # the P01 receiver checked a frame on this id
            if rec.kind is not None:
                self.rx_errors[rec.kind] += 1
                if axis is not None and rec.kind == "conflict":
                    foreign.add(axis)  # same counter, other content: a second sender
                    self.axes[axis].foreign += 1
                elif axis is not None and rec.kind in E2E_FAILURE_KINDS:
                    rt = self.axes[axis]
                    rt.consecutive_errors += 1
                    if rec.kind == "sequence":
                        rt.breaks.append(now)
                        if len(rt.breaks) > self.supervision.sequence_break_limit:
                            rt.breaks.popleft()
                continue
            if axis is None:
                continue
            if not rec.usable:
                self.rx_info["syncing"] += 1  # valid, but the sequence is not yet trusted
                continue
            rt = self.axes[axis]
            rt.consecutive_errors = 0
            if axis in newest:
                rt.superseded += 1  # newest state wins
                self.rx_info["superseded"] += 1
            assert isinstance(rec.message, LoaderState)
            newest[axis] = (rec.message, frame.timestamp)
        for axis, (msg, stamp) in newest.items():
            rt = self.axes[axis]
            age = max(0.0, wall - stamp) if wall is not None and stamp > 0.0 else 0.0
            if age > timeout:
                rt.stale += 1  # even the newest state of this frame is too old to use
                self.rx_errors["stale"] += 1
                continue
            rt.state, rt.state_time_s = msg, now - age
            rt.word.state(msg, rt.state_time_s, rt.sent_laws, rendering=self._rendering(rt, msg))
        if n >= self._max_rx:
            self.rx_errors["flood_deferred"] += 1
            if not self._flooded:
                self._event(LoopEventKind.RX_FLOOD, f"{n} frames")
            self._flooded = True
        else:
            self._flooded = False
        # a receive cycle of a state id is its state period: NONEWDATA only when a
        # whole state period (state_frames frames) passed without a frame on it
        missing, every = self._missing, self._state_frames
        for arb_id in self._state_ids:
            if arb_id in seen:
                missing[arb_id] = 0
            else:
                missing[arb_id] += 1
                if missing[arb_id] >= every:
                    missing[arb_id] = 0
                    codec.no_new_data(arb_id)
        return foreign

    def _rendering(self, rt: AxisRuntime, st: LoaderState) -> bool:
        """The loader runs our law as sent (its reported force must be one of our last
        laws): RUNNING, engaged in the commanded mode, no transition of its own under way
        (its blends last at least ``loader.fade_in_s``, a smoothstep 1.5 x longer at its
        steepest)."""
        if rt.sup.phase is not Phase.RUNNING or not st.engaged or st.mode is not rt.sup.mode:
            return False
        if st.fault or st.watchdog_latched or self.tx_fail_frames:
            return False  # (a command that could not be sent is not the loader's error)
        grace = 1.5 * self.profile.loader.fade_in_s + 2 * self.state_period_s
        return self.clock.now() - rt.transition_s > grace

    def _fly(self, now: float) -> None:
        """Step the flight model with this frame's sampled stick, then turn its state
        into each axis's flight condition (q-feel gradient, bob weight)."""
        assert self.flight is not None
        controls = {rt.axis: ControlInput(rt.state.position_m, rt.state.velocity_m_per_s)
                    for rt in self.axes.values() if rt.state is not None}
        t0 = time.perf_counter()
        fs = self.flight.step(Controls(now, controls))
        self.flight_cost.record_s(time.perf_counter() - t0)
        self.flight_state = fs
        self.flight_trace.add(now, fs.n_z_g, fs.dynamic_pressure_pa)
        for ev in self.flight.take_events():  # link lost/faded/back/implausible ...
            self.events.add(LoopEvent(ev.t_s, ev.kind, None, ev.detail))
        cfg = self.flight_config
        for rt in self.axes.values():
            mapping = cfg.mapping(rt.axis) if cfg is not None else None
            p = rt.params
            static = StaticFeel(p.gradient_n_per_m, 0.0, p.software_damping_n_s_per_m,
                                p.bob_weight_n_per_g)
            rt.bob_memory, feel = flight_feel(
                static, mapping.schedule if mapping is not None else None, fs,
                rt.bob_memory or initial_bob_state(1.0),
                mode=cfg.bob_weight if cfg is not None else _TOTAL, period_s=self.period_s,
                trim_follow_s=cfg.trim_follow_s if cfg is not None else math.inf)
            rt.condition = FlightCondition(feel.gradient_n_per_m, feel.bob_fast_n,
                                           feel.bob_trim_n, fs.n_z_g)

    # ------------------------------------------------------------------ commands

    def _command(self, rt: AxisRuntime, d: Decision, now: float) -> None:
        """Queue what ``d`` asks for (see :class:`~loader_rt.feel.supervision.Decision`)."""
        if rt.blend_offset_n and rt.sup.phase is not Phase.ENGAGING:
            # a take-over holds its offset until the loader confirms the engage
            rt.blend_offset_n = ramp_step_n(rt.blend_offset_n, rt.blend_rate_n_per_s,
                                            self.period_s)
        control, law_kind, mode = d.control, d.law, d.mode
        if law_kind is not Law.NONE:
            k, b, f = self._law(rt, d)
            state = rt.state
            x, v = (state.position_m, state.velocity_m_per_s) if state else (0.0, 0.0)
            if d.blend:
                self._start_blend(rt, self._found_n(rt) - (k * x + b * v + f),
                                  self._law_gradient(rt, d), now)
            f += rt.blend_offset_n
            if mode is CommandMode.LEGACY:
                limit = rt.params.force_limit_n
                f = max(-limit, min(limit, f))
                self._queue(ForceCommand(rt.axis, f))
                rt.applied_n = f
            else:
                # the loader renders K (x - x0) + b x' + F_ff: F here has -K x0 folded in
                out = rt.last_output
                centre = out.centre_m if law_kind is Law.FEEL and out is not None else 0.0
                if not self._gradient(rt, d, k, b, f, f + k * centre):
                    k, b, f = rt.sent if rt.sent is not None else (k, b, f)
                if d.blend or self.frames % self._centre_every[rt.axis] == 0:
                    self._queue(CentreCommand(rt.axis, centre))
            rt.sent = (k, b, f)
            rt.sent_laws.append(rt.sent)
            rendered = rt.last_rendered_n = k * x + b * v + f
            rt.trace.add(now, x, rendered)
        if law_kind is Law.NONE or mode is CommandMode.LEGACY:
            rt.gradient_sent = rt.gradient_law = None  # the next GradientCmd goes out at once
        if control is not None:
            # after the law: an ENGAGE or a mode switch finds this frame's command stored
            # (the loader takes over towards it, not towards an older one or none)
            self._queue(ControlCommand(rt.axis, control, mode))
        if control is ControlRequest.DISENGAGE:
            rt.sent = None
        elif control is None and law_kind is not Law.NONE \
                and self.frames % self._control_every[rt.axis] == 0:
            self._queue(ControlCommand(rt.axis, ControlRequest.NONE, mode))

    def _gradient(self, rt: AxisRuntime, d: Decision, k: float, b: float, f: float,
                  f_ff: float) -> bool:
        """Queue this frame's GradientCmd if it is due; False if held back (the loader
        keeps rendering the last one sent).

        Sent when its encoding changes (K, b or F_ff by one LSB or more of the DBC:
        0.05 N/m, 0.02 N s/m, 0.05 N: a smaller change would send the same bytes), but
        at most every ``gradient_min_period_s``; always at least every
        ``gradient_refresh_s`` (the loader's command watchdog), and at once for the first
        command, a change of law (feel/safe) and a blend.
        """
        raw = (k, b, f_ff)
        if raw == rt.gradient_raw:  # the same floats: the same encoding
            q = rt.gradient_q
        else:
            qk, qb, qf = self._quant[rt.axis]
            q = rt.gradient_q = (qk(k), qb(b), qf(f_ff))
            rt.gradient_raw = raw
        rt.frames_since_gradient += 1
        changed = q != rt.gradient_sent
        due = (rt.gradient_sent is None or d.blend or d.law is not rt.gradient_law
               or rt.frames_since_gradient >= self._refresh_frames
               or (changed and rt.frames_since_gradient >= self._min_frames))
        if due:
            self._queue(GradientCommand(rt.axis, k, b, f_ff))
            rt.gradient_sent, rt.gradient_law = q, d.law
            rt.frames_since_gradient = 0
            rt.gradient_sends += 1
            return True
        rt.gradient_skipped += 1
        # unchanged bytes: the loader renders exactly this law already
        return not changed

    def _law(self, rt: AxisRuntime, d: Decision) -> tuple[float, float, float]:
        """``(K, b, F)`` of the law at gain: the loader renders ``K x + b x' + F``
        (``K (x - x0)`` folded into ``F``; a legacy force is ``(0, 0, F)``)."""
        g = d.gain
        if d.law is Law.SAFE:
            lc = self.profile.loader
            rt.comp_state = None
            return g * lc.safe_gradient_n_per_m, g * lc.safe_damping_n_s_per_m, 0.0
        assert rt.state is not None, "the feel law needs a fresh state (supervision rule)"
        x, v = rt.state.position_m, rt.state.velocity_m_per_s
        rt.feel, out = step(rt.params, rt.feel, x, v, rt.condition)
        rt.last_output = out
        if d.mode is CommandMode.LEGACY and self.compensated and rt.laws is not None:
            law = rt.laws.law_at(rt.params, x)
            applied = rt.applied_n
            if rt.comp_state is None:  # switched on: continue from what is rendered now
                rt.comp_state = comp.seed(law, rt.params, x, v)
                applied = self._rendered_now(rt)
            rt.comp_state, c_out = comp.step(law, rt.params, rt.comp_state, x, v, applied)
            return 0.0, 0.0, g * c_out.force_n
        rt.comp_state = None
        if d.mode is CommandMode.LEGACY:
            return 0.0, 0.0, g * out.force_n
        k = g * out.gradient_n_per_m
        return k, g * out.damping_n_s_per_m, g * out.offset_force_n - k * out.centre_m

    def _law_gradient(self, rt: AxisRuntime, d: Decision) -> float:
        """The local spring gradient of the law ``d`` streams (the transition rate's K)."""
        if d.law is Law.SAFE:
            return d.gain * self.profile.loader.safe_gradient_n_per_m
        out = rt.last_output
        return d.gain * out.gradient_n_per_m if out is not None else 0.0

    def _found_n(self, rt: AxisRuntime) -> float:
        """The law force the loader renders now, as a take-over finds it: its own word
        (the reported force less the end stop's) while its state is fresh (about zero for
        a passive loader, its safe spring's when latched, what is left of a ramp of its
        own); else the law we sent, at the last state."""
        st = rt.state
        if st is not None and rt.state_time_s is not None and \
                self.clock.now() - rt.state_time_s <= self.profile.state_timeout_s + 1e-12:
            limit = rt.params.force_limit_n
            found = st.force_n - rt.word.stop_force(st.position_m)
            return max(-limit, min(limit, found))
        return self._rendered_now(rt)

    def _rendered_now(self, rt: AxisRuntime) -> float:
        """The force the loader renders now under the last command sent."""
        if rt.sent is None:
            return 0.0
        k, b, f = rt.sent
        if rt.state is None:
            return f
        return k * rt.state.position_m + b * rt.state.velocity_m_per_s + f

    def _start_blend(self, rt: AxisRuntime, offset_n: float, gradient_n_per_m: float,
                     now: float) -> None:
        """Start the law ``offset_n`` away from it (the force found), removed at the
        transition rate (``loader_rt.transition``), over ``blend_s`` at least."""
        if not math.isfinite(offset_n):
            offset_n = 0.0
        lc = self.profile.loader
        rate = transition_rate_n_per_s(gradient_n_per_m, lc.max_force_rate_n_per_s,
                                       lc.centring_speed_m_per_s)
        if self.blend_s > 0:
            rate = min(rate, abs(offset_n) / self.blend_s)
        rt.blend_offset_n = offset_n
        rt.blend_rate_n_per_s = rate
        rt.transition_s = now

    # ------------------------------------------------------------------ helpers

    def _queue(self, msg: Message) -> None:
        self._pending.append(self.codec.encode(msg, clip=True))

    def _decimation(self, kind: type[Any], axis: Axis | None) -> int:
        cycle = self.codec.cycle_time_s(self.codec.frame_id(kind, axis))
        if not cycle:
            return 1
        return max(1, round(cycle / self.period_s))

    def _event(self, kind: LoopEventKind | EventKind, detail: str = "",
               axis: Axis | None = None) -> None:
        self.events.add(LoopEvent(self.clock.now(), kind, axis, detail))

    def phases(self) -> dict[str, str]:
        return {rt.axis.label: rt.phase.value for rt in self.axes.values()}

    def snapshot(self) -> dict[str, Any]:
        """Live counters for STATUS= lines and the summary."""
        return {
            "frames": self.frames,
            "phases": self.phases(),
            "rx_errors": dict(self.rx_errors),
            "mode": self.feel_mode,
        }


def _word(axis: Any, profile: Profile) -> StateWord:
    """The state checks of ``axis`` (the force check where the loader's law is plain)."""
    params = PlantParams.from_config(axis, profile.loader)
    plain = axis.dead_band_m == 0.0 and not math.isfinite(axis.slew_limit_n_per_s)
    sent_every = state_period_s(profile)
    return StateWord(max(profile.period_s, sent_every), sent_every,
                     lambda x: stop_force(params, x), check_force=plain,
                     frame_period_s=profile.period_s)


__all__ = ["RX_ERROR_KINDS", "RX_UNUSED_KINDS", "AxisRuntime", "EventLog", "FeelLoop", "LoopEvent",
           "LoopEventKind", "Phase", "Trace"]
