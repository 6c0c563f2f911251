"""Supervision of one loaded axis as a pure state machine.

``supervise(config, state, inputs) -> (state, decision)``: no clock, no I/O,
no bus. The frame loop gathers the inputs (how fresh the loader's state is,
the E2E verdicts, the loader's own status bits, second senders, operator
requests), calls this once per axis per frame and sends what the decision
asks for. Every safety rule of the feel computer lives here, so it is tested
as a table (``tests/test_supervision_table.py``).

Phases::

    WAITING --fresh, healthy--> ENGAGING --loader confirms--> RUNNING
    WAITING --loader latched at start-up--> LATCHED (operator re-arm)
    ENGAGING/RUNNING --any fault--> SAFE --healthy for the hold, attempt left--> ENGAGING
    SAFE --attempts used up--> LATCHED --operator re-arm--> ENGAGING (or REARM first)
    any --stop--> STOPPING --faded out--> STOPPED (DISENGAGE)

Rules (each one a row of the table test):

- **The loader's word is the truth.** ENGAGE is re-sent every
  ``engage_retry_s`` until the loader reports engaged in the commanded mode;
  no confirmation within ``engage_timeout_s`` is a fault. A loader that drops
  out of engaged, or reports another mode than commanded (beyond
  ``mode_confirm_s`` after a switch), is a fault.
- **Bumpless take-over.** ENGAGE streams the feel law at full gain with
  ``Decision.blend``: the loop starts it from the force the loader renders now
  (about zero for a passive loader) and removes the difference only once the
  loader confirms, at the transition rate of ``loader_rt.transition`` (a spring
  centre travelling from where the stick is held), never a frame-sized step.
- **The loader's word, checked.** Besides its status bits, the loop checks the
  state stream itself (``loader_rt.runtime.word``): position against the
  integral of velocity, the reported force against the law of the commands
  sent, a frozen stream, frames above the state id's declared rate. Each is a
  :class:`StateCheck` input and a fault.
- **Faults** (state absent or older than the state timeout, consecutive E2E
  failures at the limit, a latched loader, a second sender on the axis's ids,
  commands that cannot be sent)
  put the axis on the safe law: a soft centring spring the loader renders
  from its own position (so it needs no state from us), started from the
  force being rendered (``Decision.blend``).
- **Stop is always safe.** From any phase the force actually rendered is
  faded out (the feel law, or the safe law if the axis is SAFE or its state
  goes bad while stopping: the feel law is never computed from a state the
  loop does not hold as fresh), then DISENGAGE.
- **Re-arm policy.** A loader found latched at start-up waits for the
  operator unless ``rearm_at_startup``; otherwise recovery (REARM of a
  latched loader, or ENGAGE of a passive one) is attempted after
  ``recover_hold_s`` of healthy state, at most ``rearm_attempts`` times with
  the hold growing by ``rearm_backoff`` each time; then LATCHED until an
  operator re-arm. With ``rearm_latched`` off a loader's own latch (its fault or
  watchdog bit) is LATCHED at once instead of re-armed. The count is forgiven after ``attempts_reset_s`` RUNNING.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from types import MappingProxyType
from typing import NamedTuple

from loader_rt.config import Profile, SupervisionSettings
from loader_rt.messages import CommandMode, ControlRequest, LoaderState


class Phase(enum.Enum):
    """Supervision phase of one axis."""

    WAITING = "waiting"
    """No fresh, valid loader state yet: nothing engaged."""
    ENGAGING = "engaging"
    """ENGAGE sent; fading in once the loader confirms."""
    RUNNING = "running"
    """Feel law at full gain, loader confirmed engaged in the commanded mode."""
    SAFE = "safe"
    """A fault: the safe law, recovery attempts pending."""
    LATCHED = "latched"
    """Safe law; waits for an operator re-arm (latched at start-up, attempts used up)."""
    STOPPING = "stopping"
    STOPPED = "stopped"


class Law(enum.Enum):
    """Which command law the loop streams."""

    NONE = "none"
    """Nothing (not engaged, or stopped)."""
    FEEL = "feel"
    """The feel computer's commands (legacy force or gradient set), times the gain."""
    SAFE = "safe"
    """The safe centring gradient (rendered by the loader from its own position), times the gain."""


class Evidence(enum.Enum):
    """How fresh the newest usable loader state is."""

    ABSENT = "absent"
    """Never received one."""
    FRESH = "fresh"
    """Within the state timeout (judged by the loop from reception evidence)."""
    STALE = "stale"
    """Older than the state timeout."""


class EventKind(enum.Enum):
    """What happened (typed events; text is made by :attr:`Event.text`)."""

    ENGAGE_SENT = "engage sent"
    ENGAGE_CONFIRMED = "loader confirmed engaged"
    RUNNING = "running"
    ENGAGE_TIMEOUT = "loader did not confirm engage"
    LOADER_DISENGAGED = "loader dropped out of engaged"
    MODE_MISMATCH = "loader reports another mode"
    STATE_LOST = "loader state lost"
    E2E_FAILURES = "consecutive bad loader frames"
    LOADER_LATCHED = "loader fault latched"
    FOREIGN_SENDER = "second sender on this axis's ids"
    SEND_FAILURES = "commands cannot be sent"
    STATE_INCONSISTENT = "loader state inconsistent"
    FORCE_MISMATCH = "loader force does not follow the commands"
    STATE_FROZEN = "loader state frozen"
    REARM_SENT = "re-arm sent"
    REARM_NEEDED = "loader latched at start-up: operator re-arm needed"
    REARM_EXHAUSTED = "recovery attempts used up: operator re-arm needed"
    REARM_HELD = "loader latched a fault: operator re-arm needed"
    OPERATOR_REARM = "operator re-arm"
    MODE_SWITCH = "mode switch"
    STOP_REQUESTED = "stop requested: fading out"
    STOP_ON_SAFE_LAW = "state lost while stopping: fading the safe law out"
    DISENGAGED = "faded out, disengaged"


FAULTS = frozenset({
    EventKind.ENGAGE_TIMEOUT, EventKind.LOADER_DISENGAGED, EventKind.MODE_MISMATCH,
    EventKind.STATE_LOST, EventKind.E2E_FAILURES, EventKind.LOADER_LATCHED,
    EventKind.FOREIGN_SENDER, EventKind.SEND_FAILURES, EventKind.STATE_INCONSISTENT,
    EventKind.FORCE_MISMATCH, EventKind.STATE_FROZEN,
})
"""Event kinds that put an engaged axis on the safe law."""


class StateCheck(enum.Enum):
    """A check of the loader's state stream that failed (``loader_rt.runtime.word``)."""

    INCONSISTENT = "position and velocity disagree"
    """The position change over a window is not the integral of the reported velocity."""
    FORCE = "reported force is not the law of the commands sent"
    """The loader renders something else than what it was told."""
    FROZEN = "state frozen"
    """The state repeats to the bit while it cannot (the stick moves, the commands do)."""
    OVERRATE = "state frames above their declared rate"
    """The state id carries frames well above its period: a second sender (or a replay)."""


_CHECK_EVENT = {StateCheck.INCONSISTENT: EventKind.STATE_INCONSISTENT,
                StateCheck.FORCE: EventKind.FORCE_MISMATCH,
                StateCheck.FROZEN: EventKind.STATE_FROZEN,
                StateCheck.OVERRATE: EventKind.FOREIGN_SENDER}


@dataclass(frozen=True, slots=True)
class Event:
    """One supervision event (the loop stamps it with the time and the axis)."""

    kind: EventKind
    detail: str = ""

    @property
    def text(self) -> str:
        return f"{self.kind.value}: {self.detail}" if self.detail else self.kind.value


@dataclass(frozen=True, slots=True, kw_only=True)
class SupervisionConfig(SupervisionSettings):
    """The profile's :class:`~loader_rt.config.SupervisionSettings` (their meaning and
    defaults are declared there, once) at a frame period, with the stop's fade (the
    profile's ``fade_out_s``)."""

    period_s: float
    fade_out_s: float

    @classmethod
    def from_profile(cls, profile: Profile) -> SupervisionConfig:
        """The supervision of ``profile`` at its frame period."""
        sv = profile.supervision
        return cls(period_s=profile.period_s, fade_out_s=profile.fade_out_s,
                   **{f.name: getattr(sv, f.name) for f in fields(SupervisionSettings)})


class Inputs(NamedTuple):
    """What the loop knows about one axis this frame (immutable; a named tuple, as it
    is built for every axis every frame: a frozen dataclass costs three times more)."""

    now_s: float
    evidence: Evidence
    loader: LoaderState | None = None
    """The newest usable loader state (its status bits are the loader's word)."""
    e2e_ok: bool = True
    """Consecutive E2E failures below the limit."""
    tx_ok: bool = True
    """Sending works (fewer consecutive frames with a failed send than the limit)."""
    foreign: bool = False
    """A frame from a second sender on this axis's ids arrived this frame."""
    stop: bool = False
    rearm: bool = False
    """Operator re-arm (SIGUSR1)."""
    mode: CommandMode | None = None
    """Requested command mode (None: keep)."""
    state_age_s: float | None = None
    """For the event text only."""
    e2e_failures: int = 0
    """For the event text only."""
    check: StateCheck | None = None
    """A check of the state stream that failed this frame (the loader's word, checked)."""
    check_detail: str = ""
    """For the event text only."""


@dataclass(frozen=True, slots=True)
class AxisSupervision:
    """The supervision state of one axis between frames."""

    mode: CommandMode
    phase: Phase = Phase.WAITING
    gain: float = 0.0
    stop_law: Law = Law.NONE
    confirmed: bool = False
    engage_start_s: float = 0.0
    engage_sent_s: float = 0.0
    mode_since_s: float = -math.inf
    healthy_since_s: float | None = None
    attempts: int = 0
    next_attempt_s: float = -math.inf
    running_since_s: float | None = None
    engage_when_clear: bool = False
    """A REARM was sent: engage as soon as the loader reports the latch cleared."""
    rearm_sent_s: float = -math.inf
    rendering: bool = False
    """A law may be rendered by the loader (it confirmed an engage, or the safe law is
    streamed): a stop must fade it out before it disengages."""


@dataclass(frozen=True, slots=True)
class Decision:
    """What the loop sends this frame for one axis."""

    law: Law
    gain: float
    mode: CommandMode
    """Wire mode of the law (the safe law is a gradient command)."""
    control: ControlRequest | None = None
    """A request to send now (None: only the periodic keep-alive)."""
    blend: bool = False
    """The rendered law changes here: start it from the force being rendered."""
    events: tuple[Event, ...] = ()


def initial(mode: CommandMode) -> AxisSupervision:
    """The state before the first frame."""
    return AxisSupervision(mode=mode)


def _fault(inp: Inputs) -> Event | None:
    """The data fault of this frame, if any (the loader's engaged/mode bits aside)."""
    if inp.foreign:
        return Event(EventKind.FOREIGN_SENDER)
    if inp.check is not None:
        detail = inp.check.value + (f" ({inp.check_detail})" if inp.check_detail else "")
        return Event(_CHECK_EVENT[inp.check], detail)
    if not inp.tx_ok:
        return Event(EventKind.SEND_FAILURES)
    if inp.evidence is Evidence.ABSENT:
        return Event(EventKind.STATE_LOST, "no loader state")
    if inp.evidence is Evidence.STALE:
        age = "" if inp.state_age_s is None else f"{inp.state_age_s * 1e3:.0f} ms old"
        return Event(EventKind.STATE_LOST, age)
    if not inp.e2e_ok:
        return Event(EventKind.E2E_FAILURES, f"{inp.e2e_failures} in a row")
    lv = inp.loader
    if lv is not None and (lv.watchdog_latched or lv.fault):
        return Event(EventKind.LOADER_LATCHED,
                     "fault" if lv.fault else "command watchdog")
    return None


def _data_ok(inp: Inputs) -> bool:
    return (inp.evidence is Evidence.FRESH and inp.e2e_ok and not inp.foreign
            and inp.tx_ok and inp.loader is not None and inp.check is None)


def _latched(inp: Inputs) -> bool:
    lv = inp.loader
    return lv is not None and (lv.watchdog_latched or lv.fault)


def _wire(law: Law, mode: CommandMode) -> CommandMode:
    return CommandMode.GRADIENT if law is Law.SAFE else mode


def _engage(s: AxisSupervision, now: float, events: list[Event]) -> AxisSupervision:
    events.append(Event(EventKind.ENGAGE_SENT, f"{s.mode.name.lower()} mode"))
    return replace(s, phase=Phase.ENGAGING, gain=1.0, confirmed=False, engage_start_s=now,
                   engage_sent_s=now, mode_since_s=now, healthy_since_s=None,
                   engage_when_clear=False)


def _to_safe(s: AxisSupervision, fault: Event, events: list[Event]) -> AxisSupervision:
    events.append(fault)
    return replace(s, phase=Phase.SAFE, gain=1.0, confirmed=False, healthy_since_s=None,
                   running_since_s=None, engage_when_clear=False, rendering=True)


_Step = tuple[AxisSupervision, ControlRequest | None, bool]
"""A step's result: ``(next state, request to send or None, the rendered law changes
here)`` (a plain tuple: a step runs for every axis every frame)."""

_Rule = Callable[[SupervisionConfig, AxisSupervision, Inputs, Event | None, list[Event]],
                 _Step]
"""One phase's step: ``(config, state, inputs, data fault, events) -> step``."""


def supervise(
    cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs
) -> tuple[AxisSupervision, Decision]:
    """One frame of supervision for one axis (see the module docstring).

    A steady RUNNING frame (:func:`_steady`: no request, no fault, nothing due) is
    decided without walking the rules of :func:`_supervise`, which decide it the same
    way (the table test checks every combination): it is most frames of a run, and
    the walk cost three-axis-1khz ~9 % of its whole-run speed (CPU time, 9 rounds).
    """
    if s.phase is Phase.RUNNING and _steady(s, inp):
        quiet = _QUIET_FEEL.get((s.gain, s.mode))
        if quiet is not None:
            return s, quiet
    return _supervise(cfg, s, inp)


def _steady(s: AxisSupervision, inp: Inputs) -> bool:
    """A RUNNING frame on which no rule fires: no stop or mode request, the data good
    (:func:`_data_ok`), the loader engaged in the commanded mode and not latched, no
    recovery attempts left to forgive."""
    if inp.stop or s.attempts or (inp.mode is not None and inp.mode is not s.mode):
        return False
    lv = inp.loader
    return (_data_ok(inp) and lv is not None and lv.engaged and lv.mode is s.mode
            and not _latched(inp))


def _supervise(
    cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs
) -> tuple[AxisSupervision, Decision]:
    """:func:`supervise`, every rule: a stop request, a mode request, the step of the
    phase the axis is then in (:data:`_STEPS`), then the fade of a stop or the phase's
    law. A request's control is sent unless the phase's step asks for another one; the
    law is blended if the request or the step changes it."""
    events: list[Event] = []
    fault = _fault(inp)
    before = s.phase
    control: ControlRequest | None = None
    blend = False
    if inp.stop and before is not Phase.STOPPING and before is not Phase.STOPPED:
        s, control, blend = _stop_request(s, fault, events)
        if s.phase is Phase.STOPPED:
            return s, Decision(Law.NONE, 0.0, s.mode, control, False, tuple(events))
    elif (inp.mode is not None and inp.mode is not s.mode and before is not Phase.STOPPING
          and before is not Phase.STOPPED):
        s, control, blend = _mode_request(s, inp, events)
    s, step_control, step_blend = _STEPS[s.phase](cfg, s, inp, fault, events)
    if step_control is not None:
        control = step_control
    blend = blend or step_blend
    phase = s.phase
    if phase is Phase.STOPPING:
        return _fade_out(cfg, s, control, blend, fault, events)
    if (phase is Phase.SAFE or phase is Phase.LATCHED) and not s.rendering:
        s = replace(s, rendering=True)
    return s, _decide(s, control, blend, before, events)


_ENGAGED = (Phase.ENGAGING, Phase.RUNNING)
_SAFE_LAW = (Phase.SAFE, Phase.LATCHED)


def _stop_request(s: AxisSupervision, fault: Event | None, events: list[Event]) -> _Step:
    """A stop from any phase but STOPPING/STOPPED: fade out the force actually rendered
    (the feel law, or the safe law if SAFE/LATCHED or the data is bad now); STOPPED at
    once (DISENGAGE) if nothing is rendered yet."""
    events.append(Event(EventKind.STOP_REQUESTED))
    if s.phase is Phase.WAITING or (s.phase is Phase.ENGAGING and not s.rendering):
        # nothing is rendered yet: disengage at once (in case the loader engaged unseen)
        events.append(Event(EventKind.DISENGAGED))
        return (replace(s, phase=Phase.STOPPED, gain=0.0, stop_law=Law.NONE),
                ControlRequest.DISENGAGE, False)
    if s.phase in _ENGAGED and fault is None:
        return replace(s, phase=Phase.STOPPING, stop_law=Law.FEEL), None, False
    engaged = s.phase in _ENGAGED
    if engaged:
        events.append(fault)  # type: ignore[arg-type]  # (fault is set: see above)
    # from the safe law, or a fault switching to it: the safe law at full gain
    return replace(s, phase=Phase.STOPPING, stop_law=Law.SAFE, gain=1.0), None, engaged


def _mode_request(s: AxisSupervision, inp: Inputs, events: list[Event]) -> _Step:
    """A bumpless mode switch (an engaged axis sends the new law at once, blended)."""
    assert inp.mode is not None
    events.append(Event(EventKind.MODE_SWITCH,
                        f"{s.mode.name.lower()} -> {inp.mode.name.lower()} (bumpless)"))
    s = replace(s, mode=inp.mode, mode_since_s=inp.now_s)
    if s.phase in _ENGAGED:
        return s, ControlRequest.NONE, True
    return s, None, False


def _waiting(cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs, fault: Event | None,
             events: list[Event]) -> _Step:
    """WAITING: engage on the first fresh, healthy state; a latched loader waits for the
    operator (or is re-armed at once with ``rearm_at_startup``)."""
    if not _data_ok(inp):
        return s, None, False
    now = inp.now_s
    if not _latched(inp):
        return _engage(s, now, events), ControlRequest.ENGAGE, True
    if inp.rearm:
        events.append(Event(EventKind.OPERATOR_REARM))
        return (replace(s, phase=Phase.SAFE, gain=1.0, engage_when_clear=True,
                        rearm_sent_s=now), ControlRequest.REARM, True)
    if cfg.rearm_at_startup and cfg.rearm_attempts > 0:
        return _to_safe(s, Event(EventKind.LOADER_LATCHED, "at start-up"), events), None, True
    events.append(Event(EventKind.REARM_NEEDED, "SIGUSR1 re-arms"))
    return replace(s, phase=Phase.LATCHED, gain=1.0), None, True


def _engaging(cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs, fault: Event | None,
              events: list[Event]) -> _Step:
    """ENGAGING: RUNNING once the loader confirms; ENGAGE re-sent every
    ``engage_retry_s``; a fault or no confirmation within ``engage_timeout_s``: SAFE."""
    now, lv = inp.now_s, inp.loader
    if fault is not None:
        return _to_safe(s, fault, events), None, True
    if lv is not None and lv.engaged and lv.mode is s.mode:
        # the take-over runs from here (the loop removes its offset at the transition
        # rate once the loader confirms): the axis runs the feel law at full gain
        events.append(Event(EventKind.ENGAGE_CONFIRMED))
        events.append(Event(EventKind.RUNNING))
        return (replace(s, confirmed=True, gain=1.0, phase=Phase.RUNNING, running_since_s=now,
                        rendering=True), None, False)
    if now - s.engage_start_s >= cfg.engage_timeout_s - 1e-12:
        timeout = Event(EventKind.ENGAGE_TIMEOUT, f"{cfg.engage_timeout_s:g} s")
        return _to_safe(s, timeout, events), None, True
    if now - s.engage_sent_s >= cfg.engage_retry_s - 1e-12:
        return replace(s, engage_sent_s=now), ControlRequest.ENGAGE, False
    return s, None, False


def _running(cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs, fault: Event | None,
             events: list[Event]) -> _Step:
    """RUNNING: SAFE on a fault, a loader out of engaged or in another mode (beyond
    ``mode_confirm_s`` of a switch); the attempts forgiven after ``attempts_reset_s``."""
    lv = inp.loader
    if fault is None and lv is not None:
        if not lv.engaged:
            fault = Event(EventKind.LOADER_DISENGAGED)
        elif lv.mode is not s.mode and inp.now_s - s.mode_since_s > cfg.mode_confirm_s:
            fault = Event(EventKind.MODE_MISMATCH, lv.mode.name.lower())
    if fault is not None:
        return _to_safe(s, fault, events), None, True
    if (s.attempts and s.running_since_s is not None
            and inp.now_s - s.running_since_s >= cfg.attempts_reset_s):
        return replace(s, attempts=0), None, False
    return s, None, False


def _recovering(cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs, fault: Event | None,
                events: list[Event]) -> _Step:
    """SAFE and LATCHED: the hold of healthy state, an operator re-arm, the engage after
    a re-arm took, then (SAFE only) the automatic attempts of :func:`_attempt`."""
    if not _data_ok(inp):
        return replace(s, healthy_since_s=None), None, False
    now, latched = inp.now_s, _latched(inp)
    healthy_since = s.healthy_since_s if s.healthy_since_s is not None else now
    s = replace(s, healthy_since_s=healthy_since)
    if inp.rearm:
        events.append(Event(EventKind.OPERATOR_REARM))
        s = replace(s, attempts=0, next_attempt_s=-math.inf)
        if latched:
            return (replace(s, phase=Phase.SAFE, engage_when_clear=True, rearm_sent_s=now),
                    ControlRequest.REARM, False)
        return _engage(s, now, events), ControlRequest.ENGAGE, True
    if s.engage_when_clear and not latched:
        return _engage(s, now, events), ControlRequest.ENGAGE, True
    if s.engage_when_clear and now - s.rearm_sent_s >= cfg.engage_timeout_s:
        return replace(s, engage_when_clear=False), None, False  # the re-arm did not take
    if (s.phase is Phase.SAFE and not s.engage_when_clear
            and now - healthy_since >= cfg.recover_hold_s - 1e-12
            and now >= s.next_attempt_s):
        return _attempt(cfg, s, now, latched, events)
    return s, None, False


def _attempt(cfg: SupervisionConfig, s: AxisSupervision, now: float, latched: bool,
             events: list[Event]) -> _Step:
    """An automatic recovery attempt (REARM of a latched loader, ENGAGE of a passive
    one), the next one ``rearm_backoff`` times later; LATCHED once they are used up, or
    at once for a loader's own latch without ``rearm_latched``."""
    if latched and not cfg.rearm_latched:
        events.append(Event(EventKind.REARM_HELD, "rearm_latched = false; SIGUSR1 re-arms"))
        return replace(s, phase=Phase.LATCHED), None, False
    if s.attempts >= cfg.rearm_attempts:
        events.append(Event(EventKind.REARM_EXHAUSTED,
                            f"{s.attempts} attempts; SIGUSR1 re-arms"))
        return replace(s, phase=Phase.LATCHED), None, False
    n = s.attempts + 1
    wait = cfg.recover_hold_s * cfg.rearm_backoff ** n
    s = replace(s, attempts=n, next_attempt_s=now + wait)
    if latched:
        events.append(Event(EventKind.REARM_SENT, f"attempt {n} of {cfg.rearm_attempts}"))
        return (replace(s, engage_when_clear=True, rearm_sent_s=now), ControlRequest.REARM,
                False)
    return _engage(s, now, events), ControlRequest.ENGAGE, True


def _idle(cfg: SupervisionConfig, s: AxisSupervision, inp: Inputs, fault: Event | None,
          events: list[Event]) -> _Step:
    """STOPPING and STOPPED: no phase step (a stop's fade is :func:`_fade_out`)."""
    return s, None, False


_STEPS: dict[Phase, _Rule] = {
    Phase.WAITING: _waiting, Phase.ENGAGING: _engaging, Phase.RUNNING: _running,
    Phase.SAFE: _recovering, Phase.LATCHED: _recovering,
    Phase.STOPPING: _idle, Phase.STOPPED: _idle,
}
"""The step of each phase (after a stop or mode request has been applied)."""


def _fade_out(cfg: SupervisionConfig, s: AxisSupervision, control: ControlRequest | None,
              blend: bool, fault: Event | None,
              events: list[Event]) -> tuple[AxisSupervision, Decision]:
    """STOPPING: the rendered law faded out over ``fade_out_s`` (switched to the safe
    law if the data goes bad), then DISENGAGE."""
    if s.stop_law is Law.FEEL and fault is not None:
        events.append(Event(EventKind.STOP_ON_SAFE_LAW, fault.text))
        s = replace(s, stop_law=Law.SAFE)
        blend = True
    fade = cfg.period_s / cfg.fade_out_s if cfg.fade_out_s > 0 else 1.0
    gain = max(0.0, s.gain - fade)
    s = replace(s, gain=gain)
    wire = _wire(s.stop_law, s.mode)
    if gain <= 0.0:
        events.append(Event(EventKind.DISENGAGED))
        s = replace(s, phase=Phase.STOPPED)
        return s, Decision(s.stop_law, 0.0, wire, ControlRequest.DISENGAGE, blend,
                           tuple(events))
    return s, Decision(s.stop_law, gain, wire, control, blend, tuple(events))


def _decide(s: AxisSupervision, control: ControlRequest | None, blend: bool, before: Phase,
            events: list[Event]) -> Decision:
    """The decision outside STOPPING: the phase's law, the request, the events."""
    phase = s.phase
    if phase is Phase.RUNNING or phase is Phase.ENGAGING:
        law, gain, mode = Law.FEEL, s.gain, s.mode
    elif phase is Phase.SAFE or phase is Phase.LATCHED:
        law, gain, mode = Law.SAFE, 1.0, CommandMode.GRADIENT
        if before is not Phase.SAFE and before is not Phase.LATCHED and control is None:
            control = ControlRequest.NONE  # the loader to gradient mode
    else:
        law, gain, mode = Law.NONE, 0.0, s.mode
    if events or control is not None or blend:
        return Decision(law, gain, mode, control, blend, tuple(events))
    quiet = _QUIET[law].get((gain, mode))
    return quiet if quiet is not None else Decision(law, gain, mode)


_QUIET: Mapping[Law, Mapping[tuple[float, CommandMode], Decision]] = MappingProxyType({
    law: MappingProxyType({(gain, mode): Decision(law, gain, mode)
                           for gain in (0.0, 1.0) for mode in CommandMode})
    for law in Law})
"""The decisions of a frame with nothing to send or say, made once (read-only): one
shared, frozen object per law, gain (0 or 1: outside a stop's fade the gain is one of
them) and wire mode, so a steady frame allocates none."""

_QUIET_FEEL = _QUIET[Law.FEEL]
"""(The steady frame's: looked up by gain and mode only.)"""


__all__ = [
    "FAULTS",
    "AxisSupervision",
    "Decision",
    "Event",
    "EventKind",
    "Evidence",
    "Inputs",
    "Law",
    "Phase",
    "StateCheck",
    "SupervisionConfig",
    "initial",
    "supervise",
]
