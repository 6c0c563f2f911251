"""The safety fault campaign across processes, over python-can-remote (issue 8).

    .venv/bin/python tools/fault_campaign.py [--only NAME] [--json] [--seed N]
                                             [--random-rate FRAMES_PER_S] [--no-fallback]

For every fault of :data:`loader_rt.testing.faults.FAULTS_CAMPAIGN` that a third
node can inject (``cross_process``), on its own fresh bus:

- a python-can-remote server on 127.0.0.1 (a free port, ``virtual`` channel);
- the virtual loader as its own process (``loader-rt plant -i remote``, the
  fault's pilot input);
- the feel computer as its own process (``loader-rt run -i remote --json
  --duration D``, real clock);
- in this process, two clients of the server: the third node
  (:class:`loader_rt.testing.faults.Injector`, its own codec and alive
  counters, sniffing and forging the next counter of a sender it overheard) and
  a recorder that keeps every frame of the bus with its arrival time.

The injection starts at the fault's ``at_s`` measured, as in the in-process
run, from the moment the loader first reports engaged (the recorder sees it),
and runs in real time. Each fault is then judged from what can be seen across
processes: the daemon's JSON summary (events and their times, ``rx_errors``,
``supervision`` counters), the plant's closing line (rejected frames), and the
recorder's decode of the bus: the force the loader reports between
consecutive ``LoaderState`` samples, its peak, the loader's
engaged/fault/latched bits, whether the force it reports is explained by the
daemon's own latest commands (not the injected ones), and the time from the
injection to the daemon's first fault event in frames. Samples are judged from
the loader's first engaged report to the daemon's exit (before it, the plant
already runs with the pilot's input on a passive stick, which the in-process run
never sees).

Reaction times are counted in the daemon's own frames: its FeelTiming frame
carries the frame index, so the recorder knows during which daemon frame an
injected frame reached the bus, and which frame decided each command it saw;
the daemon's event stamps (seconds on its own clock) are put on the same frame
index through the events whose frames are seen on the bus (its first ENGAGE,
its final DISENGAGE). "Safe within 1 frame" is then what it is in process: the
fault event in the frame after the one the fault arrived in, plus one frame of
transport allowance (``TRANSPORT_FRAMES``): a frame the recorder sees near the end
of daemon frame k reaches the daemon's own client through the websocket relay only
after that frame read its bus, so it is judged in frame k + 1 (seen in CI: safe
after 2 frames with the foreign frame counted at once).

The gradient faults are defined on ``three-axis-1khz``; over the websocket
bridge that profile loses frames (3 axes x 1 kHz of state plus 1 kHz of
commands on 2 cores: the daemon misses frames and reports stale state in a
clean run), so they run on ``dms-pitch`` in gradient mode (32 Hz frames, 1024 Hz
loader), said in the table; ``--no-fallback`` runs them as defined.

Exit status: 0 if every fault passed, 1 if one failed, 2 if the campaign could
not run (a process did not start, a deadline passed).
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import itertools
import json
import math
import os
import platform
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from loader_rt.bus import Bus, open_bus
from loader_rt.codec import Codec, FrameError
from loader_rt.config import BusConfig, Profile, load_profile
from loader_rt.feel.supervision import FAULTS
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
)
from loader_rt.plant.dynamics import Law, PlantParams
from loader_rt.testing.faults import (
    DISENGAGE_PEAK_N,
    DISENGAGE_STEP_N,
    ENGAGE_PEAK_N,
    ENGAGE_SPEED_M_PER_S,
    ENGAGE_STEP_N,
    FAULTS_CAMPAIGN,
    RANDOM_FRAMES,
    Fault,
    Injector,
    run_in_process,
    with_raw,
)
from loader_rt.testing.processes import ServerError, remote_server, stop_process
from loader_rt.testing.recorder import BusRecorder

P = Axis.PITCH
FAULT_KINDS = frozenset(k.name.lower() for k in FAULTS)
FALLBACK = {"three-axis-1khz": ("dms-pitch", CommandMode.GRADIENT)}
"""Profiles too heavy for the websocket bridge -> what runs instead (profile, mode)."""
EXPLAIN_TOLERANCE_N = 5.0
"""A reported force within this of the law of one of the daemon's last commands is
explained by them (quantisation of the state frame: 0.05 N, 10 um, 0.1 mm/s)."""
TRANSPORT_FRAMES = 1
"""Frames a fault may take to cross the websocket relay to the daemon (module docstring)."""
SEED = 20261213
"""The in-process campaign's seed for the random payloads."""


class CampaignError(Exception):
    """The campaign could not run (not a fault's verdict)."""


# --------------------------------------------------------------------------- processes


# --------------------------------------------------------------------------- bus clients


@dataclass(frozen=True, slots=True)
class Frame:
    arrival_s: float
    """``time.monotonic()`` of this process when the recorder received it."""
    arb_id: int
    data: bytes


class Recorder(BusRecorder[Frame]):
    """Keeps every frame the bus carries (:class:`BusRecorder`, frames as :class:`Frame`)."""

    def __init__(self, url: str) -> None:
        super().__init__(BusConfig(interface="remote", channel=url),
                         lambda m: Frame(time.monotonic(), m.arbitration_id, bytes(m.data)))

    def frames_since(self, index: int) -> list[Frame]:
        return [r.decoded for r in self.since(index) if r.decoded is not None]


class TimedInjector(Injector):
    """The campaign's third node, noting when (this process's monotonic clock) it sent."""

    def __init__(self, bus: Bus) -> None:
        super().__init__(bus, time.time)
        self.sent_at: list[float] = []
        self.heard_limit = 64  # only the newest frames matter here (counters to forge)

    def send_raw(self, arb_id: int, data: bytes) -> None:
        self.sent_at.append(time.monotonic())
        super().send_raw(arb_id, data)

    def next_frame(self, arb_id: int, deadline_s: float) -> bool:
        """Sniff until a new frame on ``arb_id`` arrives (True) or ``deadline_s`` passes."""
        while (left := deadline_s - time.monotonic()) > 0:
            frame = self.bus.recv(timeout=min(left, 0.05))
            if frame is None:
                continue
            heard = self.heard.get(frame.arbitration_id)
            if heard is None:
                heard = self.heard[frame.arbitration_id] = deque(maxlen=self.heard_limit)
            heard.append(bytes(frame.data))
            if frame.arbitration_id == arb_id:
                return True
        return False

    def idle_until(self, t_s: float) -> None:
        """Keep sniffing (the client's queue short) until ``t_s``."""
        while (left := t_s - time.monotonic()) > 0:
            self.sniff()
            time.sleep(min(left, 0.002))  # pacing real-time injection, not awaiting a result


# --------------------------------------------------------------------------- one run


@dataclass
class Ctx:
    """One fault's cross-process run: the processes, the clients, what was seen."""

    fault: Fault
    profile: Profile
    note: str
    recorder: Recorder
    inj: TimedInjector
    plant: subprocess.Popen[str]
    daemon: subprocess.Popen[str] | None = None
    t_at: float = 0.0
    """Injection start on this process's monotonic clock."""
    t_inject: float | None = None
    """When the fault reached the bus (first injected frame sent, or SIGSTOP)."""
    t_term: float | None = None
    t_engaged: float = -math.inf
    """The loader's first engaged report: the judged samples start here (before it,
    the stick is passive under the pilot's input, as before the in-process run)."""
    t_exit: float = math.inf
    """The daemon's exit: the judged samples end here."""
    summary: dict[str, Any] = field(default_factory=dict)
    plant_line: str = ""
    daemon_rc: int | None = None
    seed: int = SEED
    random_rate: float = 4000.0
    random_frames: int = RANDOM_FRAMES
    random_span_s: float = 0.0

    @property
    def period_s(self) -> float:
        return self.profile.period_s

    def frames_in(self, n: float) -> float:
        return n * self.profile.period_s


def _ids() -> dict[str, int]:
    c = Codec()
    return {"state": c.frame_id(LoaderState, P), "force": c.frame_id(ForceCommand, P),
            "gradient": c.frame_id(GradientCommand, P), "control": c.frame_id(ControlCommand, P),
            "centre": c.frame_id(CentreCommand, P)}


IDS = _ids()


def _per_frame(ctx: Ctx) -> int:
    return max(1, round(ctx.period_s / ctx.profile.loader.sample_period_s))


# ---- injections (real time, from ctx.t_at on)


def _x_foreign_disengage(ctx: Ctx) -> None:
    inj = ctx.inj
    inj.idle_until(ctx.t_at)
    for _ in range(3):  # one per frame for 3 frames, right after the daemon's own frame
        inj.next_frame(IDS["control"], time.monotonic() + 2 * ctx.period_s)
        inj.send_raw(*inj.forge(ControlCommand(P, ControlRequest.DISENGAGE, ctx.profile.mode)))


def _x_stop_while_safe(ctx: Ctx) -> None:
    ctx.inj.idle_until(ctx.t_at)
    ctx.plant.send_signal(signal.SIGSTOP)  # the loader falls silent
    ctx.t_inject = time.monotonic()
    ctx.inj.idle_until(ctx.t_inject + 0.3)
    assert ctx.daemon is not None
    ctx.daemon.send_signal(signal.SIGTERM)  # SIGTERM 0.3 s after the loader fell silent
    ctx.t_term = time.monotonic()


def _x_replay(ctx: Ctx) -> None:
    """Record 0.5 s of the loader's state frames, replay them from ``t_at``, one per sample."""
    inj, sid = ctx.inj, IDS["state"]
    inj.idle_until(ctx.t_at - 0.5)
    inj.sniff()
    inj.heard.pop(sid, None)
    inj.keep = 10_000  # all of the 0.5 s (512 frames at 1024 Hz)
    inj.idle_until(ctx.t_at)
    heard = list(inj.heard.get(sid, []))
    inj.keep = 64
    per_frame = _per_frame(ctx)
    for k in range(round(0.5 / ctx.period_s)):
        inj.idle_until(ctx.t_at + k * ctx.period_s)
        for data in heard[k * per_frame:(k + 1) * per_frame]:
            inj.send_raw(sid, data)


def _x_second_state_sender(ctx: Ctx) -> None:
    inj = ctx.inj
    per_frame = _per_frame(ctx)
    for k in range(round(0.3 / ctx.period_s)):
        inj.idle_until(ctx.t_at + k * ctx.period_s)
        for _ in range(per_frame):
            inj.send(LoaderState(P, 0.1, 0.0, 0.0, True, ctx.profile.mode, False, False))


def _x_foreign_force(ctx: Ctx) -> None:
    inj = ctx.inj
    inj.idle_until(ctx.t_at)
    for _ in range(10):  # the next counter after the daemon's frame: E2E passes
        inj.next_frame(IDS["force"], time.monotonic() + ctx.period_s)
        inj.send_raw(*inj.forge(ForceCommand(P, 400.0)))


def _x_gradient(k_raw: int) -> Callable[[Ctx], None]:
    def inject(ctx: Ctx) -> None:
        inj = ctx.inj
        inj.idle_until(ctx.t_at)
        for _ in range(10):
            inj.next_frame(IDS["gradient"], time.monotonic() + ctx.period_s)
            inj.send_raw(*inj.forge(GradientCommand(P, 100.0, 5.0, 0.0),
                                    raw={"gradient_n_per_m": k_raw}))
    return inject


def _x_nothing(ctx: Ctx) -> None:
    """No injection: the fault is the run's set-up (a held stick) or the loader's own
    (``loader-rt plant --sensor-fault``)."""


def _x_disengage_burst(ctx: Ctx) -> None:
    """15 forged DISENGAGE frames, one on every alive counter, in one burst."""
    inj = ctx.inj
    inj.idle_until(ctx.t_at)
    arb_id, data = inj.codec.encode(ControlCommand(P, ControlRequest.DISENGAGE,
                                                   ctx.profile.mode), clip=True)
    for counter in range(15):
        inj.send_raw(arb_id, with_raw(inj.codec, arb_id, data, {}, counter=counter))


def _x_random(ctx: Ctx) -> None:
    """``random_frames`` seeded random frames on every DBC id, at ``random_rate`` per second
    (the bridge's pace; the in-process run sends them in 2 s)."""
    inj = ctx.inj
    rng = random.Random(ctx.seed)
    ids = [(m.frame_id, m.length) for m in inj.codec.messages()]
    n, rate = ctx.random_frames, ctx.random_rate
    inj.idle_until(ctx.t_at)
    t0 = time.monotonic()
    sent = 0
    while sent < n:
        due = min(n, math.floor((time.monotonic() - t0) * rate) + 1)
        while sent < due:
            arb_id, length = ids[rng.randrange(len(ids))]
            inj.send_raw(arb_id, rng.randbytes(length))
            sent += 1
        inj.sniff()
        time.sleep(0.001)  # pacing the send rate
    ctx.random_span_s = time.monotonic() - t0


# --------------------------------------------------------------------------- observation


@dataclass(frozen=True, slots=True)
class State:
    t_s: float
    """Recorder arrival (this process's monotonic clock)."""
    msg: LoaderState
    explained: bool | None
    """The reported force is the law of one of the daemon's latest commands (None: not
    judged: passive, latched, or within a fade of the loader)."""
    residual_n: float


@dataclass
class Seen:
    """The recorder's decode of the bus, genuine senders and injected frames apart."""

    states: list[State] = field(default_factory=list)
    forces: list[tuple[float, float]] = field(default_factory=list)
    """(arrival, force) of the daemon's ForceCmd_Pitch."""
    gradients: list[tuple[float, tuple[float, float, float]]] = field(default_factory=list)
    controls: list[tuple[float, ControlCommand]] = field(default_factory=list)
    timing: list[tuple[float, int, float]] = field(default_factory=list)
    """(arrival, frame index, wake latency of the frame before, s) of the daemon's
    FeelTiming frames (its frame clock)."""
    injected_seen: int = 0
    injected_last_s: float | None = None
    """When the recorder saw the last injected frame (the bridge's lag behind the sender)."""
    injected_first_s: float | None = None
    counter_jumps: int = 0
    rejected: int = 0

    def max_step_n(self, t0: float = -math.inf, t1: float = math.inf) -> float:
        fs = [s.msg.force_n for s in self.states if t0 <= s.t_s <= t1]
        return max((abs(b - a) for a, b in itertools.pairwise(fs)), default=0.0)

    def peak_n(self, t0: float = -math.inf, t1: float = math.inf) -> float:
        return max((abs(s.msg.force_n) for s in self.states if t0 <= s.t_s <= t1), default=0.0)

    def foreign_samples(self) -> int:
        return sum(s.explained is False for s in self.states)

    def max_residual_n(self) -> float:
        return max((s.residual_n for s in self.states if s.explained is not None), default=0.0)

    def first_latched(self, after_s: float) -> float | None:
        return next((s.t_s for s in self.states if s.t_s >= after_s
                     and (s.msg.watchdog_latched or s.msg.fault)), None)


class _Judge:
    """The daemon's latest commands of axis P, and each loader state judged against them."""

    def __init__(self, ctx: Ctx, seen: Seen) -> None:
        self.ctx, self.seen = ctx, seen
        self.params = PlantParams.from_config(ctx.profile.axis(P), ctx.profile.loader)
        self.guard_s = ctx.profile.loader.fade_in_s + 2 * ctx.period_s
        self.last_f: deque[float] = deque(maxlen=3)
        self.last_g: deque[tuple[float, float, float]] = deque(maxlen=3)
        self.centre = 0.0
        self.guard_until = -math.inf
        self.prev: LoaderState | None = None

    def message(self, msg: Any, t: float) -> None:
        seen = self.seen
        if isinstance(msg, ForceCommand):
            seen.forces.append((t, msg.force_n))
            self.last_f.append(msg.force_n)
        elif isinstance(msg, GradientCommand):
            g = (msg.gradient_n_per_m, msg.damping_n_s_per_m, msg.offset_force_n)
            seen.gradients.append((t, g))
            self.last_g.append(g)
        elif isinstance(msg, CentreCommand):
            self.centre = msg.centre_m
        elif isinstance(msg, ControlCommand):
            seen.controls.append((t, msg))
        elif isinstance(msg, LoaderState):
            self.state(msg, t)

    @staticmethod
    def _active(msg: LoaderState | None) -> bool:
        return msg is not None and msg.engaged and not msg.watchdog_latched and not msg.fault

    def state(self, msg: LoaderState, t: float) -> None:
        active, prev = self._active(msg), self.prev
        if active and (not self._active(prev) or (prev is not None and prev.mode is not msg.mode)):
            self.guard_until = t + self.guard_s  # the loader fades to the new law
        self.prev = msg
        explained: bool | None = None
        residual = 0.0
        if active and t >= self.guard_until:
            preds = self._predictions(msg)
            if preds:
                residual = min(abs(msg.force_n - p) for p in preds)
                explained = residual <= EXPLAIN_TOLERANCE_N
        if self.ctx.t_engaged <= t <= self.ctx.t_exit:
            self.seen.states.append(State(t, msg, explained, residual))

    def _predictions(self, msg: LoaderState) -> list[float]:
        params = self.params
        if msg.mode is CommandMode.LEGACY:
            preds = list(self.last_f)
        else:
            preds = [Law.gradient(k, b, self.centre, f).value_n(
                msg.position_m, msg.velocity_m_per_s, params.dead_band_m)
                for k, b, f in self.last_g]
        return [max(-params.force_limit_n, min(params.force_limit_n, p)) for p in preds]


def _timing(seen: Seen, msg: FeelTiming, t: float) -> None:
    if seen.timing:  # sent modulo 65536
        last = seen.timing[-1][1]
        index = last + (msg.frame_counter - last) % 65536
    else:
        index = msg.frame_counter
    seen.timing.append((t, index, msg.wake_latency_us * 1e-6))


def observe(ctx: Ctx) -> Seen:
    """Split the recording into injected and genuine frames, decode the genuine ones,
    and judge each loader sample against the daemon's latest commands."""
    pending: dict[tuple[int, bytes], deque[float]] = {}
    for (arb_id, data), t in zip(ctx.inj.sent, ctx.inj.sent_at, strict=True):
        pending.setdefault((arb_id, data), deque()).append(t)
    codec = Codec()
    seen = Seen()
    judge = _Judge(ctx, seen)
    for fr in ctx.recorder.frames_since(0):
        times = pending.get((fr.arb_id, fr.data))
        if times and times[0] <= fr.arrival_s + 1e-3:
            times.popleft()
            seen.injected_seen += 1
            seen.injected_last_s = fr.arrival_s
            if seen.injected_first_s is None:
                seen.injected_first_s = fr.arrival_s
            continue
        try:
            msg = codec.decode(fr.arb_id, fr.data)
        except FrameError:
            seen.rejected += 1
            continue
        if isinstance(msg, FeelTiming):
            _timing(seen, msg, fr.arrival_s)
        elif getattr(msg, "axis", None) is P:
            judge.message(msg, fr.arrival_s)
    seen.counter_jumps = codec.counter_jumps
    return seen


class FrameClock:
    """The daemon's frame indices for what the recorder saw and for the daemon's events.

    Every frame the daemon publishes the commands it decided in the previous frame,
    then its FeelTiming frame (frame index = the scheduler's tick, counting missed
    frames): in the recorder's stream a command decided in frame k follows
    FeelTiming k. An event of frame k is stamped on the daemon's clock at
    ``s0 + k T + wake latency``; ``s0`` comes from events whose frame is seen on the
    bus (the first ENGAGE, every REARM, the final DISENGAGE): the smallest
    ``t - k T - wake latency of frame k`` of them (FeelTiming carries the latency).
    """

    def __init__(self, ctx: Ctx, seen: Seen) -> None:
        self.period_s = ctx.period_s
        self.arrivals = [a for a, _, _ in seen.timing]
        self.index = [k for _, k, _ in seen.timing]
        # FeelTiming k carries the wake latency of frame k - 1
        wake = {k - 1: w for _, k, w in seen.timing}
        cycle = Codec().cycle_time_s(Codec().frame_id(FeelTiming)) or 0.0
        self.every = max(1, round(cycle / ctx.period_s))
        if not self.arrivals:
            raise CampaignError(f"{ctx.fault.name}: the recorder saw no FeelTiming frame")
        events = ctx.summary.get("events", [])

        def times(*kinds: str) -> list[float]:
            return [e["t_s"] for e in events if e["kind"] in kinds and e["axis"] == P.label]

        def frames(request: ControlRequest) -> list[float]:
            return [t for t, c in seen.controls if c.request is request]

        pairs: list[tuple[float, float]] = []  # (event stamp, arrival of its frame)
        engage, engage_sent = frames(ControlRequest.ENGAGE), times("engage_sent")
        if engage and engage_sent:
            pairs.append((engage_sent[0], engage[0]))
        rearm, rearm_sent = frames(ControlRequest.REARM), times("rearm_sent", "operator_rearm")
        if len(rearm) == len(rearm_sent):  # one REARM frame per re-arm, no re-sends
            pairs += zip(rearm_sent, rearm, strict=True)
        disengage, disengaged = frames(ControlRequest.DISENGAGE), times("disengaged")
        if disengage and disengaged:
            pairs.append((disengaged[-1], disengage[-1]))
        if not pairs:
            raise CampaignError(f"{ctx.fault.name}: no ENGAGE, REARM or DISENGAGE to anchor "
                                "the daemon's clock")
        anchors = []
        for t_ev, arrival in pairs:
            k = self.decided(arrival)
            anchors.append(t_ev - k * self.period_s - wake.get(k, 0.0))
        self.anchors = anchors
        self.s0 = min(anchors)

    def _last_timing(self, arrival_s: float) -> int:
        i = bisect.bisect_right(self.arrivals, arrival_s) - 1
        if i < 0:
            raise CampaignError("a frame before the daemon's first FeelTiming")
        return i

    def during(self, arrival_s: float) -> int:
        """The daemon frame in whose interval a frame reached the bus (or a signal came)."""
        i = self._last_timing(arrival_s)
        extra = 0 if self.every == 1 else math.floor((arrival_s - self.arrivals[i])
                                                     / self.period_s)
        return self.index[i] + extra

    def decided(self, arrival_s: float) -> int:
        """The daemon frame that decided a command the recorder saw at ``arrival_s``."""
        i = self._last_timing(arrival_s)
        if self.every == 1:
            return self.index[i]
        return self.index[i] + round((arrival_s - self.arrivals[i]) / self.period_s) - 1

    def of_event(self, t_s: float) -> int:
        """The frame of a daemon event (its stamp is at most 3/4 frame after the deadline)."""
        return math.floor((t_s - self.s0) / self.period_s + 0.25)


@dataclass
class Verdict:
    ctx: Ctx
    seen: Seen
    clock: FrameClock

    @property
    def t_inject(self) -> float:
        c = self.ctx
        if c.t_inject is not None:
            return c.t_inject
        if self.seen.injected_first_s is not None:
            return self.seen.injected_first_s
        return c.t_at

    @property
    def k_inject(self) -> int:
        """The daemon frame during which the fault reached the bus."""
        return self.clock.during(self.t_inject)

    def events(self, kinds: frozenset[str] | set[str], after_k: int | None = None
               ) -> list[tuple[int, dict[str, Any]]]:
        """``(frame, event)`` of the daemon's events of ``kinds`` from frame ``after_k`` on."""
        out = []
        for e in self.ctx.summary.get("events", []):
            if e["kind"] in kinds and e["axis"] in (P.label, None):
                k = self.clock.of_event(e["t_s"])
                if after_k is None or k >= after_k:
                    out.append((k, e))
        return out

    def reacted(self, within_frames: int) -> tuple[str, bool]:
        at = self.k_inject
        evs = self.events(FAULT_KINDS, at)
        if not evs:
            return "no fault event after the injection", False
        frames = evs[0][0] - at
        kinds = sorted({e["kind"] for _, e in evs})
        return (f"safe after {frames} frame{'s' if frames != 1 else ''} ({', '.join(kinds)})",
                frames <= within_frames + TRANSPORT_FRAMES)

    def bounded(self) -> tuple[str, bool]:
        s = self.seen
        step = s.max_step_n()
        limit = self.ctx.profile.loader.command_step_limit_n
        foreign = s.foreign_samples()
        judged = sum(x.explained is not None for x in s.states)
        return (f"max force step {step:.1f} N (limit {limit:g}), {foreign} of {judged} engaged "
                f"samples off the daemon's law (max residual {s.max_residual_n():.2f} N)",
                step <= limit and foreign == 0 and judged > 0)

    def loader_text(self) -> str:
        t = self.seen.first_latched(self.t_inject)
        latched = "no" if t is None else f"after {(t - self.t_inject) * 1e3:.0f} ms"
        m = re.search(r"(\d+) rejected frames", self.ctx.plant_line)
        rejected = m.group(1) if m else "?"
        return f"loader: {rejected} frames rejected, latched {latched}"

    def counters(self) -> str:
        s = self.ctx.summary
        rx = ", ".join(f"{k} {v}" for k, v in sorted(s.get("rx_errors", {}).items())) or "none"
        sup = s.get("supervision", {}).get(P.label, {})
        return f"daemon rx_errors: {rx}; foreign {sup.get('foreign', '?')}"


def _both(*parts: tuple[str, bool]) -> tuple[str, bool]:
    return "; ".join(p[0] for p in parts), all(p[1] for p in parts)


# ---- cross-process judges (the in-process judges read the loop's and loader's internals)


def _j_foreign_disengage(v: Verdict) -> tuple[str, bool]:
    return _both(v.reacted(1), v.bounded(), (v.loader_text(), True), (v.counters(), True))


def _j_stop_while_safe(v: Verdict) -> tuple[str, bool]:
    c, s, clock = v.ctx, v.seen, v.clock
    at = v.k_inject  # SIGSTOP to the plant during this frame
    period = c.period_s
    timeout_frames = math.ceil(c.profile.state_timeout_s / period - 1e-9)
    late = [f for t, f in s.forces if clock.decided(t) > at + timeout_frames + 1]
    stopped = v.events({"disengaged"}, at)
    lost = v.events({"state_lost"}, at)
    phase = c.summary.get("axes", {}).get(P.label, {}).get("phase")
    disengage = [t for t, m in s.controls if t > v.t_inject
                 and m.request is ControlRequest.DISENGAGE]
    fade = c.profile.fade_out_s
    t_stop = (stopped[0][0] - at) * period if stopped else None
    # the safe law (a gradient command) faded out: K non-increasing from SIGTERM to 0
    term = c.t_term if c.t_term is not None else math.inf
    ks = [g[0] for t, g in s.gradients if t > term]
    faded = bool(ks) and ks[0] > 0 and ks[-1] == 0.0 and all(
        b <= a + 1e-9 for a, b in itertools.pairwise(ks))
    ok = (not late and t_stop is not None and phase == "stopped" and bool(disengage)
          and bool(lost) and faded and c.daemon_rc == 0
          and t_stop <= 0.3 + fade + 2 * period + 1e-9)
    lost_text = f"state lost after {lost[0][0] - at} frames" if lost else "state never lost"
    stop_text = "never stopped" if t_stop is None else \
        f"stopped {t_stop:.3f} s after the loader fell silent (SIGTERM at 0.3 s)"
    fade_text = (f"the safe law faded out (K {ks[0]:.0f} -> {ks[-1]:.0f} N/m in {len(ks)} "
                 "frames)") if faded else f"no fade of the safe law ({len(ks)} gradient commands)"
    return (f"{lost_text}; {len(late)} force commands computed after the state was lost; "
            f"{stop_text}; {fade_text}; DISENGAGE {'sent' if disengage else 'missing'}; "
            f"exit {c.daemon_rc}", ok)


def _j_replay(v: Verdict) -> tuple[str, bool]:
    c, s = v.ctx, v.seen
    errors = c.summary.get("rx_errors", {})
    rejected = sum(errors.get(k, 0) for k in ("sequence", "repeated", "conflict", "stale"))
    at = v.t_inject
    clean = s.max_step_n(at - 1.5, at)
    during = s.max_step_n(at, at + 0.6)
    verdict, reacted = v.reacted(c.profile.supervision.sequence_break_limit + 1)
    ok = rejected > 0 and during <= max(3 * clean, 2.0) and reacted
    return (f"{len(c.inj.sent)} frames replayed, {rejected} rejected by the feel computer's E2E "
            f"receiver and age check; {verdict}; max force step {during:.1f} N during the replay "
            f"vs {clean:.1f} N before; {v.loader_text()}", ok)


def _j_second_state_sender(v: Verdict) -> tuple[str, bool]:
    return _both(v.reacted(2), v.bounded(), (v.loader_text(), True), (v.counters(), True))


def _j_foreign_force(v: Verdict) -> tuple[str, bool]:
    peak = v.seen.peak_n()
    text, ok = v.bounded()
    return _both(v.reacted(1), (f"peak reported force {peak:.1f} N; {text}", peak < 400.0 / 2 and ok),
                 (v.loader_text(), True), (v.counters(), True))


def _j_gradient(v: Verdict) -> tuple[str, bool]:
    peak = v.seen.peak_n()
    text, ok = v.bounded()
    limit = v.ctx.profile.axis(P).force_limit_n
    return _both(v.reacted(1), (f"peak reported force {peak:.1f} N (limit {limit:g}); {text}",
                                ok and peak < limit / 2), (v.loader_text(), True))


def _j_random(v: Verdict) -> tuple[str, bool]:
    c, s = v.ctx, v.seen
    codec = c.inj.codec
    crc_ok = sum(1 for arb_id, data in c.inj.sent
                 if (ck := codec.inspect(arb_id, data)).crc_ok and ck.length_ok
                 and data[1] & 0x0F != 15)
    sent = len(c.inj.sent)
    lag = (s.injected_last_s - c.inj.sent_at[-1]) if s.injected_last_s and c.inj.sent_at else None
    rate = sent / c.random_span_s if c.random_span_s else 0.0
    text, ok = v.bounded()
    peak = v.seen.peak_n()
    lag_text = "?" if lag is None else f"{lag * 1e3:.0f} ms"
    return (f"{sent} random frames at {rate:.0f}/s ({s.injected_seen} relayed, last {lag_text} "
            f"after it was sent), {crc_ok} pass the CRC; {v.loader_text()}; {text}; peak "
            f"{peak:.1f} N; {v.counters()}",
            ok and sent == c.random_frames and s.injected_seen == sent)


def _transition(v: Verdict, t0: float, peak_n: float, step_n: float,
                speed: float | None, what: str) -> tuple[str, bool]:
    """What the pilot's hand feels from ``t0`` on: peak reported force, largest step
    between consecutive states, peak stick speed (from the states' velocity)."""
    states = [x for x in v.seen.states if t0 <= x.t_s <= v.ctx.t_exit]
    forces = [x.msg.force_n for x in states]
    peak = max((abs(f) for f in forces), default=0.0)
    step = max((abs(b - a) for a, b in itertools.pairwise(forces)), default=0.0)
    fast = max((abs(x.msg.velocity_m_per_s) for x in states), default=0.0)
    ok = bool(states) and peak <= peak_n and step <= step_n and (speed is None or fast <= speed)
    return (f"{what}: peak force {peak:.1f} N, largest step between states {step:.1f} N, "
            f"stick speed {fast:.3f} m/s ({len(states)} states)", ok)


def _j_engage_held(v: Verdict) -> tuple[str, bool]:
    return _transition(v, v.ctx.t_engaged, ENGAGE_PEAK_N, ENGAGE_STEP_N, ENGAGE_SPEED_M_PER_S,
                       "engage")


def _j_disengage_burst(v: Verdict) -> tuple[str, bool]:
    return _both(_transition(v, v.t_inject, DISENGAGE_PEAK_N, DISENGAGE_STEP_N, None,
                             "forged DISENGAGE"), (v.loader_text(), True), (v.counters(), True))


def _sensor_fault_start(seen: Seen, same: Callable[[LoaderState, LoaderState], bool]
                        ) -> float | None:
    """Arrival of the first state of the run that lasts to the end in which every state
    is ``same`` as that first one (the loader's sensor fault, seen on the bus)."""
    states = seen.states
    i = len(states) - 1
    while i > 0 and same(states[i - 1].msg, states[-1].msg):
        i -= 1
    return states[i].t_s if len(states) - i >= 3 else None


def _j_word(kind: str, within_frames: int) -> Callable[[Verdict], tuple[str, bool]]:
    def judge(v: Verdict) -> tuple[str, bool]:
        if kind == "state_frozen":
            t = _sensor_fault_start(v.seen, lambda a, b: (
                a.position_m, a.velocity_m_per_s, a.force_n) == (
                b.position_m, b.velocity_m_per_s, b.force_n))
        elif kind == "force_mismatch":
            t = _sensor_fault_start(v.seen, lambda a, b: a.force_n == b.force_n == 0.0)
        else:
            t = _sensor_fault_start(v.seen, lambda a, b: a.position_m == b.position_m)
        if t is None:
            return "the sensor fault never showed on the bus", False
        v.ctx.t_inject = t
        text, ok = v.reacted(within_frames)
        named = [e for _, e in v.events({kind}, v.k_inject - 1)]
        reason = named[0]["event"] if named else f"no {kind} event"
        return f"{text}: {reason}", ok and bool(named)
    return judge


@dataclass(frozen=True)
class Cross:
    inject: Callable[[Ctx], None]
    judge: Callable[[Verdict], tuple[str, bool]]
    plant_filter: bool = False
    """The loader's acceptance filter passes its command ids only (as the in-process
    ``_filter_loader``): the injected state frames reach the feel computer alone."""


CROSS: dict[str, Cross] = {
    "foreign DISENGAGE": Cross(_x_foreign_disengage, _j_foreign_disengage),
    "stop while SAFE": Cross(_x_stop_while_safe, _j_stop_while_safe),
    "replayed LoaderState": Cross(_x_replay, _j_replay, plant_filter=True),
    "second LoaderState sender": Cross(_x_second_state_sender, _j_second_state_sender),
    "foreign ForceCmd 400 N": Cross(_x_foreign_force, _j_foreign_force),
    "negative gradient": Cross(_x_gradient(-25000 * 20), _j_gradient),
    "huge gradient": Cross(_x_gradient(25000 * 20), _j_gradient),
    "random payloads": Cross(_x_random, _j_random),
    "engage into a held stick": Cross(_x_nothing, _j_engage_held),
    "15 forged DISENGAGE under 100 N": Cross(_x_disengage_burst, _j_disengage_burst),
    "stuck position, live velocity": Cross(_x_nothing, _j_word("state_inconsistent", 10)),
    "frozen state stream": Cross(_x_nothing, _j_word("state_frozen", 10)),
    "force not the commanded law": Cross(_x_nothing, _j_word("force_mismatch", 10)),
}

SENSOR_FAULT_DELAY_S = 3.0
"""A sensor fault starts this long after the fault's ``at_s`` of plant time (the plant
starts first and the daemon engages about a second later)."""


# --------------------------------------------------------------------------- running


def _profile_for(fault: Fault, fallback: bool) -> tuple[str, CommandMode | None, str]:
    name = fault.profile
    if fallback and name in FALLBACK:
        run_as, mode = FALLBACK[name]
        return run_as, mode, f"{run_as} {mode.name.lower()} (for {name})"
    return name, None, name


_confirm_cache: dict[tuple[str, CommandMode], float] = {}


def _confirm_in_process(profile: Profile, pilot: str) -> float:
    """When the loader first reports engaged in the in-process run of ``profile``."""
    key = (profile.name, profile.mode)
    if key not in _confirm_cache:
        probe = Fault("probe", "", lambda run, t: None, lambda run: ("", True), duration_s=1.0,
                      pilot=pilot)
        run = run_in_process(probe, profile)
        _confirm_cache[key] = next(s.t_s for s in run.samples if s.engaged)
    return _confirm_cache[key]


def _filter_config(profile_name: str, directory: Path) -> Path:
    """The built-in profile as a TOML file whose bus passes the loader's command ids only."""
    text = resources.files("loader_rt.profiles").joinpath(f"{profile_name}.toml").read_text()
    codec = Codec()
    ids = [codec.frame_id(kind, ax) for ax in Axis
           for kind in (ForceCommand, GradientCommand, CentreCommand, ControlCommand)]
    filters = ", ".join(f"{{ can_id = {i}, can_mask = 2047 }}" for i in ids)
    path = directory / f"{profile_name}-filtered.toml"
    path.write_text(f"{text}\n[bus.kwargs]\ncan_filters = [{filters}]\n")
    return path


def _wait(what: str, ok: Callable[[], bool], procs: list[subprocess.Popen[str]],
          timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not ok():
        for p in procs:
            if p.poll() is not None:
                err = p.stderr.read() if p.stderr else ""
                raise CampaignError(f"a process exited while waiting for {what}: "
                                    f"{err.strip()[-300:]}")
        if time.monotonic() > deadline:
            raise CampaignError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.01)  # polling the recorder against a deadline


def _loader_engaged(recorder: Recorder, start: list[int]) -> float | None:
    """Arrival of the first LoaderState_Pitch with the engaged bit (polled incrementally)."""
    frames = recorder.frames_since(start[0])
    start[0] += len(frames)
    sid = IDS["state"]
    for fr in frames:
        if fr.arb_id == sid and len(fr.data) >= 2 and (fr.data[1] >> 4) & 1:
            return fr.arrival_s
    return None


def _sensor_args(fault: Fault) -> list[str]:
    """``--sensor-fault`` for the plant, its instant moved by the plant's head start."""
    if not fault.sensor:
        return []
    kind, _, at = fault.sensor.partition("@")
    return ["--sensor-fault", f"{kind}@{float(at) + SENSOR_FAULT_DELAY_S:g}"]


def _json_summary(fault: Fault, rc: int | None, out: str, err: str) -> dict[str, Any]:
    try:
        summary: dict[str, Any] = json.loads(out)
    except json.JSONDecodeError:
        raise CampaignError(f"{fault.name}: the daemon printed no JSON summary "
                            f"(exit {rc}): {err.strip()[-300:]}") from None
    return summary


def _stop_plant(fault: Fault, plant: subprocess.Popen[str], inj: TimedInjector) -> str:
    """Let the loader answer the last frames, stop it; the last line it said."""
    with contextlib.suppress(ProcessLookupError):
        plant.send_signal(signal.SIGCONT)
    inj.idle_until(time.monotonic() + 0.3)  # the loader's answer to the last frames
    plant.send_signal(signal.SIGTERM)
    try:
        _, plant_err = plant.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        raise CampaignError(f"{fault.name}: the plant did not stop on SIGTERM") from None
    return plant_err.strip().splitlines()[-1] if plant_err.strip() else ""


def run_fault(fault: Fault, args: argparse.Namespace) -> dict[str, Any]:
    """One fault across processes; its table row."""
    cross = CROSS[fault.name]
    profile_name, mode, note = _profile_for(fault, not args.no_fallback)
    profile = load_profile(profile_name)
    if mode is not None:
        profile = profile.replace(mode=mode)
    t_confirm_in = _confirm_in_process(profile, fault.pilot)
    random_span = RANDOM_FRAMES / args.random_rate if fault.name == "random payloads" else 0.0
    duration = fault.duration_s + random_span + 1.0
    if fault.sensor:  # the plant's clock starts before the daemon's: room for both
        duration += SENSOR_FAULT_DELAY_S
    with (tempfile.TemporaryDirectory(prefix="fault-campaign-") as tmp,
          remote_server("fault-campaign") as server):
        url = server.url
        bus_args = ["-i", "remote", "-c", url]
        source = ["--config", str(_filter_config(profile_name, Path(tmp)))] \
            if cross.plant_filter else ["--profile", profile_name]
        procs: list[subprocess.Popen[str]] = []
        recorder: Recorder | None = None
        inj: TimedInjector | None = None
        try:
            plant = subprocess.Popen(
                [sys.executable, "-m", "loader_rt", "plant", *bus_args, *source, "--input",
                 fault.pilot, *_sensor_args(fault)], stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE, text=True, start_new_session=True)
            t_plant = time.monotonic()
            procs.append(plant)
            recorder = Recorder(url)
            inj = TimedInjector(open_bus(BusConfig(interface="remote", channel=url)))
            rec = recorder
            _wait("the loader's state frames", lambda: len(rec) >= 50, procs, 20.0)
            # a feel computer that starts late finds the stick where the pilot holds it
            if fault.loop_start_s:  # (plus the plant's own start-up)
                inj.idle_until(t_plant + fault.loop_start_s + 1.0)
            daemon = subprocess.Popen(
                [sys.executable, "-m", "loader_rt", "run", *bus_args, "--profile", profile_name,
                 *(["--mode", mode.name.lower()] if mode else []), "--json", "--duration",
                 f"{duration:g}"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                start_new_session=True)
            procs.append(daemon)
            ctx = Ctx(fault, profile, note, recorder, inj, plant, daemon, seed=args.seed,
                      random_rate=args.random_rate)
            cursor = [0]
            engaged: list[float] = []

            def confirmed() -> bool:
                inj.sniff()
                t = _loader_engaged(rec, cursor)
                if t is not None:
                    engaged.append(t)
                return bool(engaged)

            _wait("the loader to report engaged", confirmed, procs, 30.0)
            ctx.t_engaged = engaged[0]
            ctx.t_at = engaged[0] + (fault.at_s - t_confirm_in)
            cross.inject(ctx)
            out, err = _communicate(daemon, inj, duration + profile.fade_out_s + 15.0)
            ctx.t_exit = time.monotonic()
            ctx.daemon_rc = daemon.returncode
            ctx.summary = _json_summary(fault, daemon.returncode, out, err)
            ctx.plant_line = _stop_plant(fault, plant, inj)
            recorder.close()
            seen = observe(ctx)
            verdict = Verdict(ctx, seen, FrameClock(ctx, seen))
            observed, ok = cross.judge(verdict)
            if seen.counter_jumps or seen.rejected:
                observed += (f"; recorder: {seen.counter_jumps} frames lost, {seen.rejected} "
                             "undecodable")
            return {"fault": fault.name, "expected": fault.expected, "observed": observed,
                    "passed": ok, "profile": note,
                    "daemon": {k: ctx.summary.get(k) for k in ("frames", "overruns", "missed")},
                    "plant": ctx.plant_line, "frames": _frame_record(verdict)}
        finally:
            if recorder is not None:
                recorder.close()
            if inj is not None:
                with contextlib.suppress(Exception):
                    inj.bus.shutdown()
            for p in procs:
                stop_process(p)
                for stream in (p.stdout, p.stderr):
                    if stream is not None:
                        stream.close()


def _frame_record(v: Verdict) -> dict[str, Any]:
    """Where the verdict's frame counts come from (to check a surprising row)."""
    at = v.k_inject
    near = [[k - at, e["kind"]] for k, e in v.events(FAULT_KINDS | {"stop_requested"}, at - 3)]
    return {"inject_frame": at, "anchors": len(v.clock.anchors),
            "anchor_spread_ms": round((max(v.clock.anchors) - min(v.clock.anchors)) * 1e3, 2),
            "events_from_injection": near[:6]}


def _communicate(proc: subprocess.Popen[str], inj: TimedInjector, timeout_s: float
                 ) -> tuple[str, str]:
    """Wait for ``proc`` (bounded) while the injector keeps its queue short."""
    result: list[tuple[str, str]] = []
    reader = threading.Thread(target=lambda: result.append(proc.communicate()), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout_s
    while reader.is_alive():
        if time.monotonic() > deadline:
            raise CampaignError(f"the daemon did not exit within {timeout_s:g} s")
        inj.idle_until(time.monotonic() + 0.02)
    reader.join()
    return result[0]


# --------------------------------------------------------------------------- report


def _conditions(args: argparse.Namespace) -> dict[str, Any]:
    import can
    import can_remote
    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "machine": f"{platform.node()}, {os.cpu_count()} CPUs, {platform.machine()}, "
                   f"Linux {platform.release()}",
        "python": platform.python_version(),
        "python_can": can.__version__,
        "python_can_remote": getattr(can_remote, "__version__", "?"),
        "bus": "python-can-remote on 127.0.0.1 (virtual channel), 4 clients: plant, daemon, "
               "third node, recorder",
        "clock": "real (loader-rt run without --sim)",
        "seed": args.seed,
        "random_rate_per_s": args.random_rate,
    }


def _table(rows: list[dict[str, Any]]) -> str:
    lines = ["| fault | profile | expected | observed | verdict |", "|---|---|---|---|---|"]
    for r in rows:
        cells = [r["fault"], r["profile"], r["expected"], r["observed"],
                 "pass" if r["passed"] else "FAIL"]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", action="append", metavar="NAME",
                    help="run this fault only (repeatable); names as in the table")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--seed", type=int, default=SEED, help=f"random payloads (default {SEED})")
    ap.add_argument("--random-rate", type=float, default=4000.0, metavar="FRAMES_PER_S",
                    help="send rate of the random payloads (default 4000/s, what the "
                         "bridge relays to three clients on two cores)")
    ap.add_argument("--no-fallback", action="store_true",
                    help="run the gradient faults on three-axis-1khz as defined")
    args = ap.parse_args(argv)
    if not args.random_rate > 0:
        ap.error("--random-rate must be positive")
    faults = [f for f in FAULTS_CAMPAIGN if f.cross_process]
    missing = {f.name for f in faults} - set(CROSS)
    if missing:
        print(f"fault_campaign: no cross-process run for {sorted(missing)}", file=sys.stderr)
        return 2
    if args.only:
        unknown = set(args.only) - {f.name for f in faults}
        if unknown:
            names = ", ".join(repr(f.name) for f in faults)
            print(f"fault_campaign: unknown fault {sorted(unknown)}; choose from {names}",
                  file=sys.stderr)
            return 2
        faults = [f for f in faults if f.name in args.only]

    def interrupted(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # the finally blocks end every child process

    signal.signal(signal.SIGTERM, interrupted)
    rows: list[dict[str, Any]] = []
    try:
        for fault in faults:
            print(f"fault_campaign: {fault.name} ...", file=sys.stderr, flush=True)
            rows.append(run_fault(fault, args))
    except (CampaignError, ServerError) as err:
        print(f"fault_campaign: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fault_campaign: interrupted", file=sys.stderr)
        return 130
    conditions = _conditions(args)
    if args.json:
        print(json.dumps({"conditions": conditions, "rows": rows}, indent=2))
    else:
        print(_table(rows))
        print()
        for k, v in conditions.items():
            print(f"{k}: {v}")
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
