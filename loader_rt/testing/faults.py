"""The safety fault campaign: inject a fault into a closed loop, observe, judge.

Used by ``tests/test_fault_campaign.py`` (every fault, simulated clock,
in-process bus, deterministic) and ``tools/fault_campaign.py`` (the faults a
third node can inject, across processes over python-can-remote).

A run is the feel computer (:class:`~loader_rt.runtime.loop.FeelLoop`) against
the virtual loader in lockstep, plus an :class:`Injector`: a third node with its
own codec (its own alive counters, as a real foreign node has) that can also
sniff the bus and forge the next counter of a sender it overheard. Each
:class:`Fault` starts at ``at_s``; the run records, at every loader sample, the
force the loader renders, whether the command it renders is one the feel
computer sent, the law's coefficients, and per frame the axis phase. The
fault's judge turns that into (observed text, passed).
"""

from __future__ import annotations

import itertools
import math
import random
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from e2e.p01 import e2e_p01_protect

from loader_rt.bus import Bus, make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, Profile, load_profile, state_period_s
from loader_rt.feel.supervision import FAULTS, EventKind, Phase
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import parse_input
from loader_rt.plant.process import Halt
from loader_rt.plant.sensor import parse_sensor_fault
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.dbc_link import DbcLink
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameTick
from loader_rt.runtime.sim import SimWorld

_run_ids = itertools.count()
P = Axis.PITCH


class Injector:
    """A third node on the bus: its own codec and alive counters; sniffs and forges.

    Parameters
    ----------
    bus
        Its own connection to the bus under test.
    stamp
        The clock its frames are stamped with (the simulated clock in a lockstep).
    """

    def __init__(self, bus: Bus, stamp: Callable[[], float]) -> None:
        self.bus = bus
        self.codec = Codec()
        self.stamp = stamp
        self.sent: list[tuple[int, bytes]] = []
        self.heard: dict[int, deque[bytes]] = {}
        """The newest frames overheard per id (bounded), for replays and counter forging."""
        self.heard_limit = 4096

    def send_raw(self, arb_id: int, data: bytes) -> None:
        self.bus.send(make_frame(arb_id, data, timestamp=self.stamp()))
        self.sent.append((arb_id, data))

    def send(self, msg: Message) -> None:
        """Send with the injector's own alive counter (a plain foreign node)."""
        self.send_raw(*self.codec.encode(msg, clip=True))

    def sniff(self) -> None:
        """Read what the bus carried since the last call."""
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            heard = self.heard.get(frame.arbitration_id)
            if heard is None:
                heard = self.heard[frame.arbitration_id] = deque(maxlen=self.heard_limit)
            heard.append(bytes(frame.data))

    def forge(self, msg: Message, *, raw: dict[str, int] | None = None) -> tuple[int, bytes]:
        """``msg`` with the counter that follows the last one overheard on its id (a
        sniffing attacker), optionally with raw signal values outside the DBC range."""
        arb_id, data = self.codec.encode(msg, clip=True)
        heard = self.heard.get(arb_id)
        counter = (heard[-1][1] & 0x0F) + 1 if heard else 0
        return arb_id, with_raw(self.codec, arb_id, data, raw or {}, counter=counter % 15)


def with_raw(codec: Codec, arb_id: int, data: bytes, raw: dict[str, int], *,
             counter: int | None = None) -> bytes:
    """``data`` with signal fields set to raw integers (any value the field's bits hold,
    in or out of the DBC range) and, optionally, another alive counter; E2E CRC redone."""
    info = next(m for m in codec.messages() if m.frame_id == arb_id)
    v = int.from_bytes(data, "little")
    for name, value in raw.items():
        shift, length = FIELD_BITS[(info.message_type, name)]
        mask = (1 << length) - 1
        v = (v & ~(mask << shift)) | ((value & mask) << shift)
    if counter is not None:
        v = (v & ~(0x0F << 8)) | (counter << 8)
    buf = bytearray(v.to_bytes(info.length, "little"))
    if info.data_id is not None:
        e2e_p01_protect(buf, info.data_id, increment_counter=False)
    return bytes(buf)


FIELD_BITS: dict[tuple[type[Message], str], tuple[int, int]] = {
    (GradientCommand, "gradient_n_per_m"): (12, 20),
    (GradientCommand, "damping_n_s_per_m"): (32, 17),
    (ForceCommand, "force_n"): (12, 18),
}
"""Bit position and length of the fields the campaign writes raw (checked against the
DBC in the test)."""


# --------------------------------------------------------------------------- observation


@dataclass
class Sample:
    """One loader sample of the observed axis."""

    t_s: float
    force_n: float
    """Law force the loader renders from this sample on."""
    engaged: bool
    latched: bool
    ours: bool
    """The command the loader renders is one the feel computer sent (or none/safe spring)."""
    gradient_n_per_m: float
    damping_n_s_per_m: float
    total_force_n: float = 0.0
    """What ``LoaderState.Force`` reports: the law force plus the end stop's."""
    position_m: float = 0.0
    velocity_m_per_s: float = 0.0


@dataclass
class Run:
    """What one campaign run recorded."""

    fault: Fault
    profile: Profile
    samples: list[Sample] = field(default_factory=list)
    phases: list[tuple[float, Phase]] = field(default_factory=list)
    loop: FeelLoop | None = None
    loader: VirtualLoader | None = None
    injector: Injector | None = None
    daemon_forces: set[float] = field(default_factory=set)
    daemon_gradients: set[tuple[float, float, float]] = field(default_factory=set)
    force_cmds_after: list[tuple[float, float]] = field(default_factory=list)
    """(time, force) of every ForceCmd the feel computer sent."""

    # ---- derived figures
    def max_step_n(self, t0: float = -math.inf, t1: float = math.inf) -> float:
        fs = [s.force_n for s in self.samples if t0 <= s.t_s <= t1]
        return max((abs(b - a) for a, b in itertools.pairwise(fs)), default=0.0)

    def state_samples(self, t0: float = -math.inf, t1: float = math.inf) -> list[Sample]:
        """The samples at which the loader reports a state (every state period)."""
        every = state_period_s(self.profile)
        return [s for s in self.samples if t0 <= s.t_s <= t1
                and abs(s.t_s / every - round(s.t_s / every)) < 1e-6]

    def transition_figures(self, t0: float, t1: float = math.inf) -> tuple[float, float, float]:
        """(peak |reported force|, largest force step between consecutive states, peak
        stick speed) over ``[t0, t1]``: what a pilot's hand feels of a transition."""
        states = self.state_samples(t0, t1)
        forces = [s.total_force_n for s in states]
        peak = max((abs(f) for f in forces), default=0.0)
        step = max((abs(b - a) for a, b in itertools.pairwise(forces)), default=0.0)
        speed = max((abs(s.velocity_m_per_s) for s in self.samples if t0 <= s.t_s <= t1),
                    default=0.0)
        return peak, step, speed

    def foreign_samples(self) -> int:
        return sum(not s.ours for s in self.samples)

    def first_phase(self, phases: Sequence[Phase], after_s: float) -> float | None:
        return next((t for t, p in self.phases if t >= after_s and p in phases), None)

    def event_times(self, kinds: Sequence[Any]) -> list[float]:
        assert self.loop is not None
        return [e.t_s for e in self.loop.events if e.kind in kinds]

    def first_fault_s(self, after_s: float) -> float | None:
        times = [t for t in self.event_times(tuple(FAULTS)) if t >= after_s]
        return min(times) if times else None


# --------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class Fault:
    """One injected fault and what must happen."""

    name: str
    expected: str
    inject: Callable[[Run, float], None]
    """Called every frame with the frame time (inject from ``at_s`` on)."""
    judge: Callable[[Run], tuple[str, bool]]
    profile: str = "dms-pitch"
    at_s: float = 2.0
    duration_s: float = 4.0
    pilot: str = "sine:10@1.0"
    cross_process: bool = True
    """A third node can inject it (the tool runs it across processes)."""
    setup: Callable[[Run], None] | None = None
    loop_start_s: float = 0.0
    """The feel computer's first frame (before it, the loader runs alone: a stick held by
    the pilot runs to its stop)."""
    sensor: str = ""
    """A sensor fault of the loader (``loader_rt.plant.sensor``: ``KIND@AT_S``)."""


def _frames(run: Run, n: float) -> float:
    return n * run.profile.period_s


def reacted(run: Run, within_frames: float, *, also: Sequence[EventKind] = ()) -> tuple[str, bool]:
    """Judge: the axis left the feel law within ``within_frames`` of the fault."""
    at = run.fault.at_s
    t = run.first_fault_s(at)
    kinds = sorted({e.kind.name.lower() for e in run.loop.events  # type: ignore[union-attr]
                    if (e.t_s >= at and e.kind in FAULTS) or e.kind in also})
    if t is None:
        return f"no fault event after {at:g} s", False
    frames = (t - at) / run.profile.period_s
    return f"safe after {frames:.0f} frames ({', '.join(kinds)})", frames <= within_frames + 1e-6


def _no_foreign_and_bounded(run: Run) -> tuple[str, bool]:
    step = run.max_step_n()
    limit = run.profile.loader.command_step_limit_n
    foreign = run.foreign_samples()
    return (f"max force step {step:.1f} N (limit {limit:g}), {foreign} samples on a foreign "
            "command", step <= limit and foreign == 0)


def _both(*judges: Callable[[Run], tuple[str, bool]]) -> Callable[[Run], tuple[str, bool]]:
    def judge(run: Run) -> tuple[str, bool]:
        parts = [j(run) for j in judges]
        return "; ".join(p[0] for p in parts), all(p[1] for p in parts)
    return judge


def _at(run: Run, t: float, n_frames: float = 1) -> bool:
    """True during the ``n_frames`` frames from the fault time."""
    return run.fault.at_s - 1e-9 <= t < run.fault.at_s + _frames(run, n_frames) - 1e-9


# ---- injections


def _lost_engage_setup(run: Run) -> None:
    """A lossy link in front of the loader drops the first two ENGAGE frames."""
    assert run.loader is not None
    codec = Codec()
    control_id = codec.frame_id(ControlCommand, P)
    bus = run.loader.bus
    dropped = [0]

    class Lossy:
        def recv(self, timeout: float = 0.0) -> Any:
            while True:
                frame = bus.recv(timeout=timeout)
                if frame is None or frame.arbitration_id != control_id or dropped[0] >= 2:
                    return frame
                if (frame.data[1] >> 4) & 0x3 == ControlRequest.ENGAGE:
                    dropped[0] += 1
                    continue
                return frame

        def send(self, msg: Any, timeout: float | None = None) -> None:
            bus.send(msg, timeout=timeout)

    run.loader.bus = Lossy()


def _judge_lost_engage(run: Run) -> tuple[str, bool]:
    assert run.loop is not None
    sent = run.event_times([EventKind.ENGAGE_SENT])
    confirmed = run.event_times([EventKind.ENGAGE_CONFIRMED])
    retry = run.loop.supervision.engage_retry_s
    retry_frames = math.ceil(retry / run.profile.period_s - 1e-9)  # re-sent on a frame
    ok = bool(confirmed) and confirmed[0] <= sent[0] + _frames(run, 2 * retry_frames + 2)
    running = run.first_phase([Phase.RUNNING], 0.0)
    return (f"ENGAGE re-sent, confirmed after {(confirmed[0] - sent[0]) * 1e3:.0f} ms, running at "
            f"{running:.2f} s" if confirmed and running is not None else "never confirmed", ok)


def _loader_disengages(run: Run, t: float) -> None:
    if _at(run, t):
        assert run.loader is not None
        sup = run.loader.supervisor(P)
        sup.command(ControlCommand(P, ControlRequest.DISENGAGE, sup.mode), t, 0.0)


def _judge_never_commands_passive(run: Run) -> tuple[str, bool]:
    """While the loader is passive, the axis is not RUNNING (beyond the reaction frames)."""
    at = run.fault.at_s
    passive = [s.t_s for s in run.samples if s.t_s >= at and not s.engaged]
    running = {round(t, 9) for t, p in run.phases if p is Phase.RUNNING}
    bad = [t for t in passive if round(t, 9) in running and t > at + _frames(run, 2)]
    return f"{len(bad)} frames RUNNING against a passive loader", not bad


def _foreign_disengage(run: Run, t: float) -> None:
    inj = run.injector
    assert inj is not None
    if _at(run, t, 3):
        inj.send_raw(*inj.forge(ControlCommand(P, ControlRequest.DISENGAGE, run.profile.mode)))


def _silence(run: Run, t: float) -> None:
    if _at(run, t):
        assert run.loader is not None
        run.loader.halt = Halt(t)  # the plant process is stopped: nothing is sent
    if t >= run.fault.at_s + 0.3:
        assert run.loop is not None
        run.loop.request_stop()  # SIGTERM 0.3 s after the loader fell silent


def _judge_stop_while_safe(run: Run) -> tuple[str, bool]:
    at = run.fault.at_s
    timeout = run.profile.state_timeout_s
    late = [f for t, f in run.force_cmds_after if t > at + timeout + _frames(run, 1)]
    assert run.loop is not None
    stopped = run.first_phase([Phase.STOPPED], at)
    fade = run.profile.fade_out_s
    ok = not late and stopped is not None and stopped <= at + 0.3 + fade + _frames(run, 2)
    return (f"{len(late)} force commands computed after the state was lost; stopped at "
            f"{stopped if stopped is None else round(stopped, 3)} s on the safe law", ok)


def _replay(run: Run, t: float) -> None:
    """Record 0.5 s of the loader's state frames, replay them from ``at_s`` at the rate
    the loader sent them."""
    inj = run.injector
    assert inj is not None
    state_id = inj.codec.frame_id(LoaderState, P)
    at = run.fault.at_s
    if at - 0.5 <= t < at:
        inj.sniff()
    elif at <= t < at + 0.5:
        heard = list(inj.heard.get(state_id, ()))
        # the loader's state frames per feel-computer frame (one per state period,
        # loader.state_period_s: one per frame by default), replayed at that rate
        per_frame = max(1, round(run.profile.period_s / state_period_s(run.profile)))
        k = round((t - at) / run.profile.period_s) * per_frame
        for data in heard[k:k + per_frame]:
            inj.send_raw(state_id, data)
    else:
        inj.bus.recv(timeout=0.0)  # keep the sniffer's queue short
        while inj.bus.recv(timeout=0.0) is not None:
            pass


def _filter_loader(run: Run) -> None:
    """The loader's acceptance filter passes its command ids only: the injected state
    frames reach the feel computer alone, so its own defences are what is tested."""
    assert run.loader is not None
    codec = run.loader.codec
    ids = [codec.frame_id(kind, axis) for axis in run.loader.axes
           for kind in (ForceCommand, GradientCommand, CentreCommand, ControlCommand)]
    run.loader.bus.set_filters([{"can_id": i, "can_mask": 0x7FF} for i in ids])


def _judge_replay(run: Run) -> tuple[str, bool]:
    assert run.loop is not None and run.injector is not None
    errors = run.loop.rx_errors
    rejected = errors["sequence"] + errors["repeated"] + errors["conflict"] + errors["stale"]
    clean = run.max_step_n(0.5, run.fault.at_s)
    during = run.max_step_n(run.fault.at_s, run.fault.at_s + 0.6)
    ok = rejected > 0 and during <= max(3 * clean, 2.0)
    verdict, in_time = reacted(run, run.profile.supervision.sequence_break_limit + 1)
    return (f"{len(run.injector.sent)} frames replayed, {rejected} rejected by the feel "
            f"computer's E2E receiver and age check; {verdict}; max force step {during:.1f} N "
            f"during the replay vs {clean:.1f} N before", ok and in_time)


def _delay_setup(run: Run) -> None:
    """A delay line in front of the feel computer: from ``at_s`` state frames arrive 80 ms late."""
    assert run.loop is not None
    link = run.loop.link
    assert isinstance(link, DbcLink)
    bus, clock = link.bus, run.loop.clock
    held: list[Any] = []
    at, delay = run.fault.at_s, 0.08

    class Delayed:
        def recv(self, timeout: float = 0.0) -> Any:
            now = clock.now()
            while (frame := bus.recv(timeout=0.0)) is not None:
                held.append(frame)
            if held and (now < at or held[0].timestamp <= now - delay):
                return held.pop(0)
            return None

        def send(self, msg: Any, timeout: float | None = None) -> None:
            bus.send(msg, timeout=timeout)

    link.bus = Delayed()  # type: ignore[assignment]


def _flood(run: Run, t: float) -> None:
    inj = run.injector
    assert inj is not None
    if run.fault.at_s <= t < run.fault.at_s + 0.5:
        for i in range(1000):
            inj.send_raw(0x7E0, i.to_bytes(8, "little"))


def _judge_flood(run: Run) -> tuple[str, bool]:
    assert run.loop is not None
    deferred = run.loop.rx_errors["flood_deferred"]
    stale = run.loop.rx_errors["stale"]
    verdict, in_time = reacted(run, run.profile.state_timeout_s / run.profile.period_s + 2)
    return (f"receive bounded ({deferred} frames hit the budget), {stale} stale states dropped; "
            f"{verdict}", deferred > 0 and in_time)


def _second_state_sender(run: Run, t: float) -> None:
    inj = run.injector
    assert inj is not None
    if run.fault.at_s <= t < run.fault.at_s + 0.3:
        # the loader's state frames per feel-computer frame (one per state period,
        # loader.state_period_s: one per frame by default), replayed at that rate
        per_frame = max(1, round(run.profile.period_s / state_period_s(run.profile)))
        for _ in range(per_frame):
            inj.send(LoaderState(P, 0.1, 0.0, 0.0, True, run.profile.mode, False, False))


def _foreign_force(run: Run, t: float) -> None:
    inj = run.injector
    assert inj is not None
    inj.sniff()
    if _at(run, t, 10):
        inj.send_raw(*inj.forge(ForceCommand(P, 400.0)))  # the next counter: E2E passes


def _judge_not_rendered(value: float) -> Callable[[Run], tuple[str, bool]]:
    def judge(run: Run) -> tuple[str, bool]:
        peak = max(abs(s.force_n) for s in run.samples)
        assert run.loader is not None
        sup = run.loader.supervisor(P)
        return (f"peak rendered force {peak:.1f} N; loader: {sup.implausible} implausible, "
                f"{run.loader.rx_errors['conflict']} counter conflicts, latched: "
                f"{sup.latch_reason or 'no'}", peak < value / 2 and run.foreign_samples() == 0)
    return judge


def _gradient(k_raw: int) -> Callable[[Run, float], None]:
    def inject(run: Run, t: float) -> None:
        inj = run.injector
        assert inj is not None
        if _at(run, t, 10):
            inj.sniff()
            inj.send_raw(*inj.forge(GradientCommand(P, 100.0, 5.0, 0.0),
                                    raw={"gradient_n_per_m": k_raw}))
        else:
            inj.sniff()
    return inject


def _judge_gradients_bounded(run: Run) -> tuple[str, bool]:
    lc = run.profile.loader
    ks = [s.gradient_n_per_m for s in run.samples]
    bs = [s.damping_n_s_per_m for s in run.samples]
    ok = all(0.0 <= k <= lc.max_gradient_n_per_m for k in ks) and all(
        0.0 <= b <= lc.max_damping_n_s_per_m for b in bs)
    return (f"rendered gradients {min(ks):.0f}..{max(ks):.0f} N/m, damping {min(bs):.0f}.."
            f"{max(bs):.0f} N s/m", ok)


RANDOM_FRAMES = 100_000


def _random_payloads(run: Run, t: float) -> None:
    inj = run.injector
    assert inj is not None
    at, span = run.fault.at_s, 2.0
    if not at <= t < at + span:
        return
    rng: random.Random = run.__dict__.setdefault("_rng", random.Random(20261213))
    ids = [(m.frame_id, m.length) for m in inj.codec.messages()]
    frames = run.__dict__.setdefault("_frames_sent", [0])
    n_frames = round(span / run.profile.period_s)
    k = round((t - at) / run.profile.period_s)
    quota = RANDOM_FRAMES * (k + 1) // n_frames - frames[0]
    for _ in range(quota):
        arb_id, length = ids[rng.randrange(len(ids))]
        inj.send_raw(arb_id, rng.randbytes(length))
    frames[0] += quota


def _judge_random(run: Run) -> tuple[str, bool]:
    assert run.loader is not None and run.loop is not None and run.injector is not None
    codec = run.injector.codec
    crc_ok = sum(1 for arb_id, data in run.injector.sent
                 if (c := codec.inspect(arb_id, data)).crc_ok and c.length_ok
                 and data[1] & 0x0F != 15)
    text, ok = _judge_gradients_bounded(run)
    step = run.max_step_n()
    limit = run.profile.loader.command_step_limit_n
    sent = len(run.injector.sent)
    implausible = sum(run.loader.supervisor(a).implausible for a in run.loader.axes)
    return (f"{sent} random frames, {crc_ok} pass the CRC; loader: {implausible} implausible, "
            f"{run.foreign_samples()} samples on a foreign command; {text}; max force step "
            f"{step:.1f} N", ok and step <= limit and sent == RANDOM_FRAMES)


# ---- transitions (issue 18): what the pilot's hand feels

ENGAGE_PEAK_N, ENGAGE_STEP_N, ENGAGE_SPEED_M_PER_S = 45.0, 6.0, 0.25
"""Engaging into a held stick: peak reported force, largest step between consecutive
states, stick speed (the acceptance of issue 18)."""
DISENGAGE_PEAK_N, DISENGAGE_STEP_N = 130.0, 15.0
"""Forged DISENGAGE frames under a 100 N hand: peak force and largest state step."""


def _judge_transition(peak_n: float, step_n: float, speed: float | None,
                      start: Callable[[Run], float | None],
                      what: str) -> Callable[[Run], tuple[str, bool]]:
    def judge(run: Run) -> tuple[str, bool]:
        t0 = start(run)
        if t0 is None:
            return f"{what}: never happened", False
        peak, step, v = run.transition_figures(t0)
        ok = peak <= peak_n and step <= step_n and (speed is None or v <= speed)
        text = (f"{what} at {t0:.2f} s: peak force {peak:.1f} N, largest step between "
                f"states {step:.1f} N, stick speed {v:.3f} m/s")
        return text, ok
    return judge


def _first_event(kind: EventKind, after: Callable[[Run], float] = lambda r: 0.0
                 ) -> Callable[[Run], float | None]:
    def first(run: Run) -> float | None:
        times = [t for t in run.event_times([kind]) if t >= after(run)]
        return min(times) if times else None
    return first


def _hang(run: Run, t: float) -> None:
    """The loader process hangs for 0.4 s at ``at_s`` (no sample, no state), then resumes."""
    assert run.loader is not None
    if _at(run, t):
        run.loader.halt = Halt(t, run.fault.at_s + 0.4)  # nothing integrated, nothing sent


def _switch_mode(run: Run, t: float) -> None:
    if _at(run, t):
        assert run.loop is not None
        other = (CommandMode.GRADIENT if run.profile.mode is CommandMode.LEGACY
                 else CommandMode.LEGACY)
        run.loop.request_mode(other)


def _forged_disengage_burst(run: Run, t: float) -> None:
    """15 forged DISENGAGE frames, one for every alive counter (a forger that does not
    know the counter), in one burst."""
    inj = run.injector
    assert inj is not None
    if _at(run, t):
        codec = inj.codec
        arb_id, data = codec.encode(ControlCommand(P, ControlRequest.DISENGAGE,
                                                   run.profile.mode), clip=True)
        for counter in range(15):
            inj.send_raw(arb_id, with_raw(codec, arb_id, data, {}, counter=counter))


def _judge_word(check: str, within_frames: float) -> Callable[[Run], tuple[str, bool]]:
    """Judge: a fault with the check's event within ``within_frames`` of the fault."""
    kinds = {"inconsistent": EventKind.STATE_INCONSISTENT, "frozen": EventKind.STATE_FROZEN,
             "force": EventKind.FORCE_MISMATCH}

    def judge(run: Run) -> tuple[str, bool]:
        text, ok = reacted(run, within_frames)
        assert run.loop is not None
        named = [e for e in run.loop.events if e.kind in (kinds[check], *kinds.values())]
        reason = named[0].detail if named else "no reason named"
        ms = ((run.first_fault_s(run.fault.at_s) or math.inf) - run.fault.at_s) * 1e3
        return f"{text} after {ms:.0f} ms: {reason}", ok and bool(named)
    return judge


FAULTS_CAMPAIGN: tuple[Fault, ...] = (
    Fault("lost ENGAGE", "ENGAGE re-sent until the loader confirms; RUNNING only then",
          lambda run, t: None, _judge_lost_engage, setup=_lost_engage_setup, at_s=0.0,
          cross_process=False),
    Fault("loader disengages", "safe within 2 frames, never RUNNING against a passive loader",
          _loader_disengages, _both(lambda r: reacted(r, 2), _judge_never_commands_passive),
          cross_process=False),
    Fault("foreign DISENGAGE", "second sender seen on Control: safe within 1 frame",
          _foreign_disengage, _both(lambda r: reacted(r, 1), _no_foreign_and_bounded)),
    Fault("stop while SAFE", "loader silent, then SIGTERM: safe law faded out, no force "
          "computed from the stale state, DISENGAGE", _silence, _judge_stop_while_safe),
    Fault("replayed LoaderState", "0.5 s of old state frames replayed to the feel computer: "
          "sequence breaks make E2E bad, safe, no force steps", _replay, _judge_replay,
          setup=_filter_loader),
    Fault("delayed LoaderState", "state frames 80 ms late: stale, safe within the state "
          "timeout", lambda run, t: None, lambda r: reacted(
              r, r.profile.state_timeout_s / r.profile.period_s + 2), setup=_delay_setup,
          cross_process=False),
    Fault("frame flood", "1000 frames per frame on another id: bounded receive, stale "
          "state dropped, safe", _flood, _judge_flood, cross_process=False),
    Fault("second LoaderState sender", "a valid foreign state stream: the loader latches at "
          "once, the feel computer goes safe, no force step", _second_state_sender,
          _both(lambda r: reacted(r, 2), _no_foreign_and_bounded)),
    Fault("foreign ForceCmd 400 N", "second sender on ForceCmd: safe within 1 frame; 400 N "
          "never rendered", _foreign_force, _both(lambda r: reacted(r, 1),
                                                  _judge_not_rendered(400.0))),
    Fault("negative gradient", "forged GradientCmd K = -25000 N/m: out of range, never "
          "rendered", _gradient(-25000 * 20), _both(lambda r: reacted(r, 1),
                                                    _judge_gradients_bounded,
                                                    _no_foreign_and_bounded),
          profile="three-axis-1khz", duration_s=3.0, pilot="sine:10@1.0"),
    Fault("huge gradient", "forged GradientCmd K = 25000 N/m (above the loader's maximum): "
          "implausible, never rendered", _gradient(25000 * 20),
          _both(lambda r: reacted(r, 1), _judge_gradients_bounded, _no_foreign_and_bounded),
          profile="three-axis-1khz", duration_s=3.0),
    Fault("random payloads", f"{RANDOM_FRAMES} random frames on every DBC id: rejected and "
          "counted, nothing destabilising rendered", _random_payloads, _judge_random,
          profile="three-axis-1khz", at_s=1.0, duration_s=3.2),
    Fault("engage into a held stick", "pilot holds 20 N, stick at its stop, then the feel "
          f"computer starts: peak <= {ENGAGE_PEAK_N:g} N, steps <= {ENGAGE_STEP_N:g} N, "
          f"stick <= {ENGAGE_SPEED_M_PER_S:g} m/s", lambda run, t: None,
          _judge_transition(ENGAGE_PEAK_N, ENGAGE_STEP_N, ENGAGE_SPEED_M_PER_S,
                            _first_event(EventKind.ENGAGE_SENT), "engage"),
          pilot="step:20", loop_start_s=2.0, at_s=2.0, duration_s=5.0),
    Fault("recovery of a held stick", "pilot holds 20 N; the loader hangs 0.4 s: safe, then "
          "the automatic recovery takes over within the same bounds", _hang,
          _judge_transition(ENGAGE_PEAK_N, ENGAGE_STEP_N, ENGAGE_SPEED_M_PER_S,
                            lambda r: r.fault.at_s, "hang and recovery"),
          pilot="step:20", at_s=2.0, duration_s=6.0, cross_process=False),
    Fault("mode switch while held", "pilot holds 20 N; legacy -> gradient: within the "
          "engage bounds", _switch_mode,
          _judge_transition(ENGAGE_PEAK_N, ENGAGE_STEP_N, ENGAGE_SPEED_M_PER_S,
                            lambda r: r.fault.at_s, "mode switch"),
          pilot="step:20", duration_s=4.0, cross_process=False),
    Fault("15 forged DISENGAGE under 100 N", "a burst of DISENGAGE on every counter under a "
          f"100 N hand: steps <= {DISENGAGE_STEP_N:g} N, peak <= {DISENGAGE_PEAK_N:g} N",
          _forged_disengage_burst,
          _judge_transition(DISENGAGE_PEAK_N, DISENGAGE_STEP_N, None, lambda r: r.fault.at_s,
                            "forged DISENGAGE"),
          pilot="step:100", duration_s=8.0),
    Fault("stuck position, live velocity", "the loader's position reads constant while its "
          "velocity is live: SAFE within 10 frames, the reason named", lambda run, t: None,
          _judge_word("inconsistent", 10), pilot="sine:20@1.0", sensor="stuck-position@2.0"),
    Fault("stuck position at 1 kHz", "the same on three-axis-1khz: SAFE within 30 ms",
          lambda run, t: None, _judge_word("inconsistent", 30), profile="three-axis-1khz",
          pilot="sine:20@1.0", sensor="stuck-position@2.0", duration_s=3.0, cross_process=False),
    Fault("frozen state stream", "the loader's states repeat with the counter running: SAFE "
          "within 10 frames, the reason named", lambda run, t: None, _judge_word("frozen", 10),
          pilot="sine:20@1.0", sensor="frozen@2.0"),
    Fault("force not the commanded law", "the loader reports engaged but its force reads "
          "zero (a dead power stage): SAFE within 10 frames, the reason named",
          lambda run, t: None, _judge_word("force", 10), pilot="sine:20@1.0",
          sensor="dead-force@2.0"),
    Fault("frozen state stream at 1 kHz", "the same on three-axis-1khz: SAFE within 30 ms",
          lambda run, t: None, _judge_word("frozen", 30), profile="three-axis-1khz",
          pilot="sine:20@1.0", sensor="frozen@2.0", duration_s=3.0, cross_process=False),
)


# --------------------------------------------------------------------------- in-process run


def run_in_process(fault: Fault, profile: Profile | None = None, *,
                   plant_profile: Profile | None = None) -> Run:
    """Run ``fault`` on the simulated clock, in one process (deterministic).

    ``plant_profile``: the virtual loader's own hardware when it differs from what the
    feel computer models (a mismatch test); default the same profile.
    """
    profile = profile or load_profile(fault.profile)
    channel = f"loader-rt-faults-{next(_run_ids)}"
    cfg = BusConfig(interface="virtual", channel=channel,
                    kwargs=(("preserve_timestamps", True),))
    buses = [open_bus(cfg) for _ in range(3)]
    clock = SimulatedClock()
    pilot = parse_input(fault.pilot, async_time_s=0.0)
    run = Run(fault, profile)
    loader = VirtualLoader(plant_profile or profile, buses[1],
                           pilot={a.axis: pilot for a in profile.axes},
                           report=parse_sensor_fault(fault.sensor) if fault.sensor else None,
                           after_sample=lambda now_s: _record(run, now_s))
    world = SimWorld(loader, clock)
    loop = FeelLoop(profile, buses[0], clock=clock, after_publish=world.advance_to,
                    sink=lambda arb_id, data, t, is_rx, /, remote_dlc=None, fd=False,
                    extended=False: _heard(run, arb_id, data, t, is_rx),
                    wall_clock=clock.now,
                    trace_capacity=math.ceil(fault.duration_s / profile.period_s) + 2)
    run.loop, run.loader = loop, loader
    run.injector = Injector(buses[2], clock.now)
    if fault.setup is not None:
        fault.setup(run)
    try:
        _frames_of(run, world, clock)
    finally:
        for bus in buses:
            bus.shutdown()
    return run


_DECODER = Codec()
"""The campaign's own decoder of what the feel computer sent (stateless decode)."""


def _heard(run: Run, arb_id: int, data: bytes, t: float, is_rx: bool) -> None:
    """A frame the feel computer sent: keep its force and gradient commands on pitch."""
    if is_rx:
        return
    try:
        msg = _DECODER.decode(arb_id, data)
    except Exception:  # the campaign's own decoder; the loop's codec encoded it
        return
    if isinstance(msg, ForceCommand) and msg.axis is P:
        run.daemon_forces.add(msg.force_n)
        run.force_cmds_after.append((t, msg.force_n))
    elif isinstance(msg, GradientCommand) and msg.axis is P:
        run.daemon_gradients.add((msg.gradient_n_per_m, msg.damping_n_s_per_m,
                                  msg.offset_force_n))


def _record(run: Run, now_s: float) -> None:
    """The loader's ``after_sample`` hook: one :class:`Sample` of pitch."""
    loader = run.loader
    assert loader is not None
    sup = loader.supervisor(P)
    report = loader.axis_state(P)
    target = sup.drive.target
    ours = True
    if sup.engaged and not sup.latched:
        if sup.mode is CommandMode.LEGACY and sup.force_cmd_n is not None:
            ours = sup.force_cmd_n in run.daemon_forces
        elif sup.mode is CommandMode.GRADIENT and sup.gradient_cmd is not None:
            ours = sup.gradient_cmd in run.daemon_gradients
    run.samples.append(Sample(now_s, report.law_force_n, sup.engaged, sup.latched, ours,
                              target.gradient_n_per_m, target.damping_n_s_per_m,
                              report.force_n, report.position_m, report.velocity_m_per_s))


def _frames_of(run: Run, world: SimWorld, clock: SimulatedClock) -> None:
    """The run's frames: the loader alone before ``loop_start_s``, then the feel
    computer's frames with the fault injected after each."""
    fault, loop = run.fault, run.loop
    assert loop is not None
    period = run.profile.period_s
    for k in range(round(fault.duration_s / period)):
        deadline = k * period
        if deadline < fault.loop_start_s - 1e-9:  # the loader alone, no feel computer
            world.advance_to(deadline)
            continue
        world.advance_before(deadline)
        clock.set(max(deadline, clock.now()))
        loop.frame(FrameTick(k, deadline, deadline, 0))
        run.phases.append((deadline, loop.axes[P].phase))
        fault.inject(run, deadline)
        if loop.stopped:
            break
    loop.flush()


def judge(run: Run) -> tuple[str, bool]:
    """The fault's verdict on ``run``: (observed, passed)."""
    return run.fault.judge(run)


__all__ = ["DISENGAGE_PEAK_N", "DISENGAGE_STEP_N", "ENGAGE_PEAK_N", "ENGAGE_SPEED_M_PER_S",
           "ENGAGE_STEP_N", "FAULTS_CAMPAIGN", "FIELD_BITS", "RANDOM_FRAMES", "Fault",
           "Injector", "Run", "Sample", "judge", "reacted", "run_in_process", "with_raw"]
