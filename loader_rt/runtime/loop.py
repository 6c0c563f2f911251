"""The feel-computer frame loop: CAN in, feel computer, CAN out, every frame.

Each frame, in this order:

1. **publish** the commands computed in the previous frame: the DAC update at
   the frame instant. This is the paper's one-iteration delay made
   deterministic: the command applied during ``[nT, (n+1)T)`` was computed
   from the state sampled at ``(n-1)T``, whatever the compute jitter;
2. **read** every pending frame from the bus (the loader's latest state);
3. **supervise** each axis (engage with fade-in, lost state, E2E failures,
   loader faults, re-arm, fade-out on stop) and **compute** the next commands.

The loop never raises on bad traffic: malformed frames are rejected by the
codec and counted; an axis without fresh, valid state gets the safe command
(the loader renders a soft centring spring with strong damping from its own
position, so it is safe even when the feel computer is blind).
"""

from __future__ import annotations

import enum
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from loader_rt.bus import Bus, make_frame
from loader_rt.codec import Codec, FrameError
from loader_rt.config import Profile
from loader_rt.feel.computer import FeelOutput, FeelParams, FeelState, gradient_force, step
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
    Message,
)
from loader_rt.runtime.clock import Clock
from loader_rt.runtime.scheduler import FrameTick
from loader_rt.runtime.timing import FrameStats


class Phase(enum.Enum):
    """Supervision phase of one axis."""

    WAITING = "waiting"
    """No valid loader state seen yet: nothing is engaged."""
    ENGAGING = "engaging"
    RUNNING = "running"
    SAFE = "safe"
    """Lost state, E2E failures or a loader fault: safe command until recovered."""
    STOPPING = "stopping"
    STOPPED = "stopped"


@dataclass
class Trace:
    """Per-frame samples of one axis, for the run summary (bounded)."""

    limit: int = 2_000_000
    time_s: list[float] = field(default_factory=list)
    position_m: list[float] = field(default_factory=list)
    command_n: list[float] = field(default_factory=list)

    def add(self, t: float, x: float, f: float) -> None:
        if len(self.time_s) < self.limit:
            self.time_s.append(t)
            self.position_m.append(x)
            self.command_n.append(f)


@dataclass
class AxisRuntime:
    """Everything the loop tracks for one axis."""

    axis: Axis
    params: FeelParams
    feel: FeelState = field(default_factory=FeelState)
    phase: Phase = Phase.WAITING
    gain: float = 0.0
    """Fade factor applied to the commands: 0 = passive, 1 = full feel."""
    state: LoaderState | None = None
    state_time_s: float | None = None
    consecutive_errors: int = 0
    healthy_since_s: float | None = None
    blend_offset_n: float = 0.0
    blend_rate_n_per_s: float = 0.0
    last_output: FeelOutput | None = None
    last_rendered_n: float = 0.0
    trace: Trace = field(default_factory=Trace)


FrameSink = Callable[[int, bytes, float, bool], None]
"""``(arbitration_id, data, timestamp_s, is_rx)``: a log writer or monitor tap."""


class FeelLoop:
    """The frame function of the daemon (``FrameScheduler.run(loop.frame)``).

    Parameters
    ----------
    profile
        The validated configuration (axes, period, loader, mode).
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
    rearm_after_s
        Re-arm a latched loader once its state has been healthy this long
        (``None``: only :meth:`request_rearm` re-arms).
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
        rearm_after_s: float | None = 1.0,
        blend_s: float = 0.2,
        wall_clock: Callable[[], float] | None = None,
    ) -> None:
        self.profile = profile
        self.bus = bus
        self.clock = clock
        self.codec = codec or Codec()
        self.stats = stats or FrameStats()
        self.after_publish = after_publish
        self.sink = sink
        self.rearm_after_s = rearm_after_s
        self.blend_s = blend_s
        self.mode = profile.mode
        self.period_s = profile.period_s
        self.axes = {
            a.axis: AxisRuntime(a.axis, FeelParams.from_axis(a, profile.period_s))
            for a in profile.axes
        }
        self.rx_errors: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []
        self.frames = 0
        self.frames_since_switch: int | None = None
        self._wall_clock = wall_clock
        self._pending: list[tuple[int, bytes]] = []
        self._stopping = False
        self._rearm_requested = False
        self._mode_request: CommandMode | None = None
        self._state_ids = {self.codec.frame_id(LoaderState, ax): ax for ax in self.axes}
        self._timing_every = self._decimation(FeelTiming, None)
        self._centre_every = {ax: self._decimation(CentreCommand, ax) for ax in self.axes}
        self._control_every = {ax: self._decimation(ControlCommand, ax) for ax in self.axes}

    # ------------------------------------------------------------------ requests

    def request_stop(self) -> None:
        """Begin the shutdown: fade the feel out over ``fade_out_s``, then disengage."""
        if not self._stopping:
            self._stopping = True
            self._event("stop requested: fading out")

    def request_mode(self, mode: CommandMode) -> None:
        """Switch legacy/gradient at the next frame, bumplessly."""
        self._mode_request = mode

    def request_rearm(self) -> None:
        """Re-arm a latched loader at the next frame (operator action)."""
        self._rearm_requested = True

    @property
    def stopped(self) -> bool:
        """True once every axis has faded out and been disengaged."""
        return all(rt.phase is Phase.STOPPED for rt in self.axes.values())

    # ------------------------------------------------------------------ the frame

    def frame(self, tick: FrameTick) -> None:
        """One feel-computer frame (see the module docstring for the order)."""
        self._publish(tick)
        if self.after_publish is not None:
            self.after_publish(tick.deadline_s)
        now = self.clock.now()
        self._read(now)
        if self._mode_request is not None:
            self._switch_mode(self._mode_request)
            self._mode_request = None
        for rt in self.axes.values():
            self._supervise(rt, now)
            self._compute(rt, now)
        self._rearm_requested = False
        self.frames += 1

    def _publish(self, tick: FrameTick) -> None:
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
        the final disengage goes out before the bus closes)."""
        stamp = self._wall_clock() if self._wall_clock is not None else self.clock.now()
        for arb_id, data in self._pending:
            self.bus.send(make_frame(arb_id, data, timestamp=stamp))
            if self.sink is not None:
                self.sink(arb_id, data, stamp, False)
        self._pending.clear()

    def _read(self, now: float) -> None:
        while True:
            frame = self.bus.recv(timeout=0.0)
            if frame is None:
                return
            arb_id, data = frame.arbitration_id, bytes(frame.data)
            if self.sink is not None:
                # real buses stamp frames on arrival (python-can timestamps, wall clock)
                stamp = frame.timestamp if self._wall_clock is not None else now
                self.sink(arb_id, data, stamp, True)
            axis = self._state_ids.get(arb_id)
            try:
                msg = self.codec.decode(arb_id, data)
            except FrameError as err:
                self.rx_errors[err.kind] += 1
                if axis is not None:
                    self.axes[axis].consecutive_errors += 1
                continue
            if isinstance(msg, LoaderState) and msg.axis in self.axes:
                rt = self.axes[msg.axis]
                rt.state, rt.state_time_s, rt.consecutive_errors = msg, now, 0

    # ------------------------------------------------------------------ supervision

    def _healthy(self, rt: AxisRuntime, now: float) -> tuple[bool, str]:
        if rt.state is None or rt.state_time_s is None:
            return False, "no loader state"
        if now - rt.state_time_s > self.profile.state_timeout_s:
            return False, f"loader state lost ({(now - rt.state_time_s) * 1e3:.0f} ms old)"
        if rt.consecutive_errors >= self.profile.loader.e2e_failure_limit:
            return False, f"{rt.consecutive_errors} consecutive bad loader frames"
        if rt.state.watchdog_latched or rt.state.fault:
            return False, "loader fault latched"
        return True, ""

    def _supervise(self, rt: AxisRuntime, now: float) -> None:
        healthy, why = self._healthy(rt, now)
        label = rt.axis.label
        if self._stopping and rt.phase not in (Phase.STOPPING, Phase.STOPPED):
            if rt.phase in (Phase.WAITING,):
                rt.phase = Phase.STOPPED
            else:
                rt.phase = Phase.STOPPING
            return
        if rt.phase is Phase.WAITING:
            if healthy:
                self._engage(rt, now)
            elif rt.state is not None and (rt.state.watchdog_latched or rt.state.fault):
                rt.phase = Phase.SAFE
                rt.healthy_since_s = None
        elif rt.phase in (Phase.ENGAGING, Phase.RUNNING):
            if not healthy:
                self._event(f"{label}: {why}: safe command")
                self._enter_safe(rt)
        elif rt.phase is Phase.SAFE:
            latched = rt.state is not None and (rt.state.watchdog_latched or rt.state.fault)
            fresh = (
                rt.state_time_s is not None
                and now - rt.state_time_s <= self.profile.state_timeout_s
                and rt.consecutive_errors < self.profile.loader.e2e_failure_limit
            )
            if not fresh:
                rt.healthy_since_s = None
                return
            if rt.healthy_since_s is None:
                rt.healthy_since_s = now
            held = now - rt.healthy_since_s
            auto = self.rearm_after_s is not None and held >= self.rearm_after_s
            if latched and (auto or self._rearm_requested):
                self._event(f"{label}: loader back: re-arm")
                self._queue(ControlCommand(rt.axis, ControlRequest.REARM, self.mode))
            elif not latched and (auto or self._rearm_requested or rt.state is None):
                self._engage(rt, now)

    def _engage(self, rt: AxisRuntime, now: float) -> None:
        self._event(f"{rt.axis.label}: engage ({self.mode.name.lower()} mode)")
        rt.phase = Phase.ENGAGING
        rt.gain = 0.0
        rt.blend_offset_n = 0.0
        rt.healthy_since_s = None
        self._queue(ControlCommand(rt.axis, ControlRequest.ENGAGE, self.mode))

    def _enter_safe(self, rt: AxisRuntime) -> None:
        rt.phase = Phase.SAFE
        rt.healthy_since_s = None
        # continuity: start the safe law from the force being rendered, fade the gap out
        safe = self._safe_command_force(rt)
        self._start_blend(rt, rt.last_rendered_n - safe)
        self._queue(ControlCommand(rt.axis, ControlRequest.NONE, CommandMode.GRADIENT))

    def _safe_command_force(self, rt: AxisRuntime) -> float:
        lc = self.profile.loader
        if rt.state is None:
            return 0.0
        return (
            lc.safe_gradient_n_per_m * rt.state.position_m
            + lc.safe_damping_n_s_per_m * rt.state.velocity_m_per_s
        )

    def _start_blend(self, rt: AxisRuntime, offset_n: float) -> None:
        rt.blend_offset_n = offset_n
        rt.blend_rate_n_per_s = abs(offset_n) / self.blend_s if self.blend_s > 0 else float("inf")

    def _switch_mode(self, mode: CommandMode) -> None:
        if mode is self.mode:
            return
        self._event(f"mode switch {self.mode.name.lower()} -> {mode.name.lower()} (bumpless)")
        old = self.mode
        self.mode = mode
        for rt in self.axes.values():
            out = rt.last_output
            if out is None or rt.state is None or rt.phase not in (Phase.RUNNING, Phase.ENGAGING):
                continue
            x, v = rt.state.position_m, rt.state.velocity_m_per_s
            before = self._mode_force(old, rt, out, x, v)
            after = self._mode_force(mode, rt, out, x, v)
            self._start_blend(rt, rt.blend_offset_n + before - after)
            self._queue(ControlCommand(rt.axis, ControlRequest.NONE, mode))

    def _mode_force(
        self, mode: CommandMode, rt: AxisRuntime, out: FeelOutput, x: float, v: float
    ) -> float:
        """Force the loader renders under ``mode`` at ``x``, ``x'`` (faded)."""
        if mode is CommandMode.LEGACY:
            return rt.gain * out.force_n
        return rt.gain * gradient_force(out, x, v)

    # ------------------------------------------------------------------ commands

    def _compute(self, rt: AxisRuntime, now: float) -> None:
        period = self.period_s
        lc = self.profile.loader
        if rt.blend_offset_n:
            decay = rt.blend_rate_n_per_s * period
            if abs(rt.blend_offset_n) <= decay:
                rt.blend_offset_n = 0.0
            else:
                rt.blend_offset_n -= decay if rt.blend_offset_n > 0 else -decay
        if rt.phase in (Phase.WAITING, Phase.STOPPED):
            return
        if rt.phase is Phase.SAFE:
            self._queue(
                GradientCommand(
                    rt.axis, lc.safe_gradient_n_per_m, lc.safe_damping_n_s_per_m, rt.blend_offset_n
                )
            )
            rt.last_rendered_n = self._safe_command_force(rt) + rt.blend_offset_n
            self._keepalive(rt, CommandMode.GRADIENT)
            return
        if rt.phase is Phase.ENGAGING:
            rt.gain = min(1.0, rt.gain + (period / lc.fade_in_s if lc.fade_in_s > 0 else 1.0))
            if rt.gain >= 1.0:
                rt.phase = Phase.RUNNING
        elif rt.phase is Phase.STOPPING:
            fade = self.profile.fade_out_s
            rt.gain = max(0.0, rt.gain - (period / fade if fade > 0 else 1.0))
        assert rt.state is not None
        x, v = rt.state.position_m, rt.state.velocity_m_per_s
        rt.feel, out = step(rt.params, rt.feel, x, v)
        rt.last_output = out
        g = rt.gain
        if self.mode is CommandMode.LEGACY:
            force = g * out.force_n + rt.blend_offset_n
            limit = rt.params.force_limit_n
            force = max(-limit, min(limit, force))
            self._queue(ForceCommand(rt.axis, force))
            rt.last_rendered_n = force
        else:
            self._queue(
                GradientCommand(
                    rt.axis,
                    g * out.gradient_n_per_m,
                    g * out.damping_n_s_per_m,
                    g * out.offset_force_n + rt.blend_offset_n,
                )
            )
            if self.frames % self._centre_every[rt.axis] == 0:
                self._queue(CentreCommand(rt.axis, out.centre_m))
            rt.last_rendered_n = g * gradient_force(out, x, v) + rt.blend_offset_n
        rt.trace.add(now, x, rt.last_rendered_n)
        if rt.phase is Phase.STOPPING and g <= 0.0:
            self._queue(ControlCommand(rt.axis, ControlRequest.DISENGAGE, self.mode))
            rt.phase = Phase.STOPPED
            self._event(f"{rt.axis.label}: faded out, disengaged")
            return
        self._keepalive(rt, self.mode)

    def _keepalive(self, rt: AxisRuntime, mode: CommandMode) -> None:
        if self.frames % self._control_every[rt.axis] == 0:
            self._queue(ControlCommand(rt.axis, ControlRequest.NONE, mode))

    # ------------------------------------------------------------------ helpers

    def _queue(self, msg: Message) -> None:
        self._pending.append(self.codec.encode(msg, clip=True))

    def _decimation(self, kind: type[Any], axis: Axis | None) -> int:
        cycle = self.codec.cycle_time_s(self.codec.frame_id(kind, axis))
        if not cycle:
            return 1
        return max(1, round(cycle / self.period_s))

    def _event(self, text: str) -> None:
        self.events.append((self.clock.now(), text))

    def phases(self) -> dict[str, str]:
        return {rt.axis.label: rt.phase.value for rt in self.axes.values()}

    def snapshot(self) -> dict[str, Any]:
        """Live counters for STATUS= lines and the summary."""
        return {
            "frames": self.frames,
            "phases": self.phases(),
            "rx_errors": dict(self.rx_errors),
            "mode": self.mode.name.lower(),
        }


__all__ = ["AxisRuntime", "FeelLoop", "Phase", "Trace"]
