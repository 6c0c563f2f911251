"""The lean loader paths against the general code, bit for bit.

``VirtualLoader(lean=True)`` runs the closed-form held-law sample and the law
force inline and, through :meth:`VirtualLoader.run_samples`, whole runs of
samples in one tight loop; ``SimWorld(batch=True)`` hands it the samples between
two feel-computer frames. ``lean=False`` / ``batch=False`` is the general code
(:func:`loader_rt.plant.dynamics.advance`, ``law_force``, one ``sample`` call per
sample), the reference. Both run the same closed loop -- the real feel loop, the
real codec, the in-process bus -- and every number must be the same float:
loader-rate traces, every frame on the bus with its stamp, the feel loop's own
trace, the loader's counters and final state. The scenarios cover what makes the
lean path hand over to the general one: commands at every frame, a mode switch,
fades (engage, watchdog latch), pilot steps, sines, chirps and recorded
profiles, the end stops, the force limit, friction, a dead band, a slew limit,
transport delay (commands due between frames), a second sender, a silent feel
computer (watchdog mid-batch).
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
from collections.abc import Callable
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, Profile, load_profile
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
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Chirp, RecordedProfile, Sine, Step
from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.sim import Shifted, SimWorld

_ids = itertools.count()
P = Axis.PITCH

Hook = Callable[[FrameTick, FeelLoop, Any], None]


def _closed_loop(profile: Profile, pilot: PilotForce, seconds: float, *, lean: bool,
                 hook: Hook | None = None, silent_after_s: float | None = None,
                 maps_limit: int | None = None) -> dict[str, Any]:
    """Run the lockstep (feel loop + virtual loader + tap) and fingerprint everything
    (``maps_limit``: the loader's held-law cache that small)."""
    cfg = BusConfig(interface="loader-rt-inproc", channel=f"plant-batch-{next(_ids)}",
                    kwargs=(("preserve_timestamps", True),))
    buses = [open_bus(cfg) for _ in range(4)]
    fc_bus, loader_bus, tap, inject = buses
    clock = SimulatedClock()
    frames: list[tuple[int, bytes, float, bool]] = []
    loader = VirtualLoader(profile, loader_bus, pilot={a.axis: pilot for a in profile.axes},
                           lean=lean)
    if maps_limit is not None:
        loader.maps.limit = maps_limit
    world = SimWorld(loader, clock, tap=tap, batch=lean,
                     sink=lambda i, d, t, rx: frames.append((i, d, t, rx)))
    ticker = SimulatedTicker(clock, advance_before=world.advance_before)
    sched = FrameScheduler(profile.period_s, ticker)
    loop = FeelLoop(profile, fc_bus, clock=ticker.clock, stats=sched.stats,
                    after_publish=world.advance_to, sink=None, wall_clock=clock.now,
                    trace_capacity=round(seconds / profile.period_s) + 2)
    injector = (Codec(), inject)

    def frame(tick: FrameTick) -> None:
        loop.frame(tick)
        if hook is not None:
            hook(tick, loop, injector)

    try:
        asyncio.run(sched.run(frame, max_frames=round(seconds / profile.period_s),
                              start_delay_s=0.0))
        if silent_after_s is not None:  # the feel computer goes quiet: the loader alone
            end = seconds + silent_after_s
            t = seconds
            while t < end:
                t += profile.period_s
                world.advance_before(t)
                world.advance_to(t)
    finally:
        for b in buses:
            b.shutdown()
    tight = loader.tight_samples
    out: dict[str, Any] = {"frames": frames, "samples": loader.samples,
                           "tx": loader.tx_frames, "rx": loader.rx_frames,
                           "rx_errors": dict(loader.rx_errors), "clock": clock.now()}
    for ax, tr in world.traces.items():
        out[f"loader.{ax.label}"] = (list(tr.time_s), list(tr.position_m), list(tr.force_n))
    for ax, rt in loop.axes.items():
        out[f"frame.{ax.label}"] = (rt.trace.time_s, rt.trace.position_m, rt.trace.command_n)
        out[f"state.{ax.label}"] = loader.axis_state(ax)
        sup = loader.supervisor(ax)
        out[f"sup.{ax.label}"] = (sup.engaged, sup.latched, sup.fault, sup.mode, sup.ignored,
                                  sup.implausible, sup.e2e_failures, sup.latch_reason)
    return out | {"tight": tight} if lean else out


def _same(profile: Profile, pilot: PilotForce, seconds: float, **kw: Any) -> dict[str, Any]:
    lean = _closed_loop(profile, pilot, seconds, lean=True, **kw)
    ref = _closed_loop(profile, pilot, seconds, lean=False, **kw)
    assert lean.keys() == ref.keys() | {"tight"}
    for key in ref:
        # == on floats would let -0.0 pass for 0.0: compare the reprs
        assert repr(lean[key]) == repr(ref[key]), f"{key} differs between lean and general"
    return lean


def _switch_at(t_s: float) -> Hook:
    def hook(tick: FrameTick, loop: FeelLoop, injector: Any) -> None:
        if abs(tick.deadline_s - t_s) < 1e-9:
            other = (CommandMode.GRADIENT if loop.mode is CommandMode.LEGACY
                     else CommandMode.LEGACY)
            loop.request_mode(other)
    return hook


def _inject_at(t_s: float, msg: Any) -> Hook:
    """A second sender's frame between two feel-computer frames (its own counters)."""
    def hook(tick: FrameTick, loop: FeelLoop, injector: Any) -> None:
        if abs(tick.deadline_s - t_s) < 1e-9:
            codec, bus = injector
            arb, data = codec.encode(msg)
            bus.send(make_frame(arb, data, timestamp=t_s))
    return hook


def _raw_at(frames_at: dict[float, list[tuple[int, bytes, bool]]]) -> Hook:
    """Raw frames (id, bytes, extended) sent between two feel-computer frames at the
    given deadlines: corrupt, foreign, unknown, not for this loader."""
    def hook(tick: FrameTick, loop: FeelLoop, injector: Any) -> None:
        for t_s, frames in frames_at.items():
            if abs(tick.deadline_s - t_s) < 1e-9:
                _, bus = injector
                for arb, data, ext in frames:
                    bus.send(can.Message(arbitration_id=arb, data=data, timestamp=t_s,
                                         is_extended_id=ext) if ext
                             else make_frame(arb, data, timestamp=t_s))
    return hook


def _bad_frames() -> dict[float, list[tuple[int, bytes, bool]]]:
    """Mid-run rubbish for a three-axis loader at the frame rate (each kind counted)."""
    codec = Codec()
    roll, pitch = Axis.ROLL, Axis.PITCH
    arb, data = codec.encode(GradientCommand(axis=roll, gradient_n_per_m=800.0,
                                             damping_n_s_per_m=5.0, offset_force_n=0.0))
    crc_bad = bytes([data[0] ^ 0x5A, *data[1:]])
    state_id, state = codec.encode(LoaderState(axis=pitch, position_m=0.0, velocity_m_per_s=0.0,
                                               force_n=0.0, engaged=True,
                                               mode=CommandMode.GRADIENT, fault=False,
                                               watchdog_latched=False), clip=True)
    timing_id, timing = codec.encode(FeelTiming(frame_counter=7, wake_latency_us=1.0,
                                                compute_us=2.0, overruns=0, missed=0), clip=True)
    return {
        0.35: [(arb, crc_bad, False), (0x7FE, b"\x00" * 8, False), (arb, data[:-1], False)],
        0.4: [(timing_id, bytes([timing[0] ^ 1, *timing[1:]]), False),
                 (timing_id, timing, False), (arb, data, True)],
        0.5: [(state_id, state, False)],  # a second sender on pitch's own state id
    }


DMS = load_profile("dms-pitch")
F5E = load_profile("f5e-pitch")
THREE = load_profile("three-axis-1khz")
THREE_EVERY = dataclasses.replace(  # a state every sample: legacy mode allowed
    THREE, loader=dataclasses.replace(THREE.loader, state_period_s=0.0))
GRAD = dataclasses.replace(DMS, mode=CommandMode.GRADIENT)
RECORDED = RecordedProfile((0.3, 0.6, 0.9, 1.2), (0.0, 15.0, 15.0, -5.0))

SCENARIOS: list[tuple[str, Profile, PilotForce, float, dict[str, Any]]] = [
    ("dms-step", DMS, Shifted(Step(20.0), 0.5), 2.0, {}),
    ("dms-step-between-samples", DMS, Step(20.0, 0.7003), 1.5, {}),
    ("dms-sine", DMS, Sine(10.0, 2.0, 0.25), 1.5, {}),
    ("f5e-chirp", F5E, Chirp(10.0, 0.5, 4.0, 0.8, 0.3), 1.6, {}),
    ("dms-recorded", DMS, RECORDED, 1.6, {}),
    ("dms-gradient", GRAD, Step(20.0, 0.6), 1.5, {}),
    ("dms-switch-mode", DMS, Step(20.0, 0.4), 2.0, {"hook": _switch_at(1.0)}),
    ("dms-end-stop", DMS, Step(400.0, 0.6), 1.5, {}),
    ("dms-force-limit", DMS.replace_axes(force_limit_n=60.0), Step(150.0, 0.6), 1.5, {}),
    ("dms-friction", DMS.replace_axes(friction_n=2.0, breakout_n=4.0), Step(20.0, 0.6),
     1.5, {}),
    ("dms-dead-band", GRAD.replace_axes(dead_band_m=0.004), Step(20.0, 0.6), 1.5, {}),
    ("dms-slew", DMS.replace_axes(slew_limit_n_per_s=2000.0), Step(20.0, 0.6), 1.5, {}),
    ("dms-ideal", dataclasses.replace(DMS, loader=dataclasses.replace(
        DMS.loader, ideal_continuous=True)), Step(20.0, 0.6), 1.5, {}),
    ("dms-transport-delay", dataclasses.replace(DMS, loader=dataclasses.replace(
        DMS.loader, transport_delay_s=0.0041)), Step(20.0, 0.6), 1.5, {}),
    ("dms-second-sender", DMS, Step(20.0, 0.5), 1.5,
     {"hook": _inject_at(1.0, ForceCommand(axis=P, force_n=3.0))}),
    ("dms-watchdog-mid-batch", DMS, Step(20.0, 0.5), 1.0, {"silent_after_s": 0.6}),
    ("three-axis", THREE, Step(20.0, 0.3), 0.8, {}),
    ("three-axis-legacy", dataclasses.replace(THREE, mode=CommandMode.LEGACY),
     Step(20.0, 0.3), 0.6, {}),
    # a loader at the frame rate: every sample is at a deadline, with frames to receive
    ("three-axis-switch-mode", THREE_EVERY, Step(20.0, 0.3), 0.9, {"hook": _switch_at(0.5)}),
    ("three-axis-bad-frames", THREE, Step(20.0, 0.3), 0.7, {"hook": _raw_at(_bad_frames())}),
    ("three-axis-watchdog", THREE, Step(20.0, 0.3), 0.6, {"silent_after_s": 0.4}),
    ("three-axis-sine", THREE, Sine(10.0, 7.0, 0.2), 0.8, {}),
    ("three-axis-end-stop", THREE, Step(900.0, 0.3), 0.8, {}),
    ("three-axis-friction", THREE.replace_axes(friction_n=2.0, breakout_n=4.0),
     Step(20.0, 0.3), 0.6, {}),
    ("three-axis-dead-band", THREE.replace_axes(dead_band_m=0.003), Step(20.0, 0.3), 0.6, {}),
    ("three-axis-transport-delay", dataclasses.replace(THREE, loader=dataclasses.replace(
        THREE.loader, transport_delay_s=0.00043)), Step(20.0, 0.3), 0.6, {}),
]


@pytest.mark.parametrize(("name", "profile", "pilot", "seconds", "kw"), SCENARIOS,
                         ids=[s[0] for s in SCENARIOS])
def test_lean_paths_give_the_general_numbers(name: str, profile: Profile, pilot: PilotForce,
                                             seconds: float, kw: dict[str, Any]) -> None:
    out = _same(profile, pilot, seconds, **kw)
    # the scenario ran the closed loop (not two empty runs that agree)
    assert out["samples"] > 0.9 * seconds / profile.loader.sample_period_s
    assert out["tx"] > 0 and out["frames"]
    x = out["loader.pitch"][1]
    assert max(abs(v) for v in x) > 1e-4
    if name in TIGHT:  # and the tight loop did run most of the samples
        assert out["tight"] > 0.5 * out["samples"], out["tight"]


TIGHT = {"dms-step", "dms-step-between-samples", "dms-gradient", "dms-switch-mode",
         "dms-transport-delay", "dms-second-sender", "dms-watchdog-mid-batch"}


def test_scenarios_reach_the_events_they_are_named_after() -> None:
    """The reference runs do hit the regimes the lean path must hand over for."""
    stop = _closed_loop(DMS, Step(400.0, 0.6), 1.5, lean=False)
    assert max(stop["loader.pitch"][1]) > DMS.axes[0].travel_m
    limited = _closed_loop(DMS.replace_axes(force_limit_n=60.0), Step(150.0, 0.6), 1.5,
                           lean=False)
    assert max(abs(f) for f in limited["loader.pitch"][2]) >= 60.0 - 1e-6
    silent = _closed_loop(DMS, Step(20.0, 0.5), 1.0, lean=False, silent_after_s=0.6)
    assert silent["sup.pitch"][1], "the watchdog never latched"
    second = _closed_loop(DMS, Step(20.0, 0.5), 1.5, lean=False,
                          hook=_inject_at(1.0, ForceCommand(axis=P, force_n=3.0)))
    assert second["rx"] > 0
    three_stop = _closed_loop(THREE, Step(900.0, 0.3), 0.8, lean=False)
    assert max(three_stop["loader.pitch"][1]) > THREE.axis(P).travel_m
    bad = _closed_loop(THREE, Step(20.0, 0.3), 0.7, lean=False, hook=_raw_at(_bad_frames()))
    for kind in ("crc", "unknown_id", "length", "foreign"):
        assert bad["rx_errors"].get(kind, 0) >= 1, (kind, bad["rx_errors"])
    assert bad["sup.pitch"][1] and bad["sup.pitch"][2], "the second sender did not latch pitch"
    quiet = _closed_loop(THREE, Step(20.0, 0.3), 0.6, lean=False, silent_after_s=0.4)
    assert all(quiet[f"sup.{a.axis.label}"][1] for a in THREE.axes), "no watchdog latch"
    switched = _closed_loop(THREE_EVERY, Step(20.0, 0.3), 0.9, lean=False, hook=_switch_at(0.5))
    assert switched["sup.pitch"][3] is CommandMode.LEGACY


# --------------------------------------------------------------------------- loader alone

_COMMANDS = st.one_of(
    st.builds(lambda f: ForceCommand(axis=P, force_n=f), st.floats(-40.0, 40.0)),
    st.builds(lambda k, b, f: GradientCommand(axis=P, gradient_n_per_m=k, damping_n_s_per_m=b,
                                              offset_force_n=f),
              st.floats(0.0, 4000.0), st.floats(0.0, 60.0), st.floats(-30.0, 30.0)),
    st.builds(lambda x: CentreCommand(axis=P, centre_m=x), st.floats(-0.05, 0.05)),
    st.sampled_from([ControlCommand(axis=P, request=r, mode=m)
                     for r in (ControlRequest.ENGAGE, ControlRequest.DISENGAGE,
                               ControlRequest.NONE, ControlRequest.REARM)
                     for m in (CommandMode.LEGACY, CommandMode.GRADIENT)]),
)


def _loader_alone(script: list[tuple[int, Any]], pilot: PilotForce, n: int, state_every: int,
                  *, lean: bool) -> tuple[Any, ...]:
    """A feel computer that sends ``script`` (sample index, command) on a real bus; the
    lean loader runs the samples between two sends with run_samples, the reference
    one sample() each."""
    cfg = BusConfig(interface="loader-rt-inproc", channel=f"plant-batch-{next(_ids)}",
                    kwargs=(("preserve_timestamps", True),))
    fc, lb = open_bus(cfg), open_bus(cfg)
    codec = Codec()
    seen: list[tuple[float, float, float]] = []
    loader = VirtualLoader(DMS, lb, pilot={P: pilot}, state_every=state_every, lean=lean,
                           observer=lambda a, t, x, f: seen.append((t, x, f)))
    dt = loader.period_s
    out: list[tuple[int, bytes, float]] = []
    todo = sorted(script, key=lambda c: c[0])
    try:
        k = 0
        while k < n:
            while todo and todo[0][0] <= k:
                arb, data = codec.encode(todo.pop(0)[1], clip=True)
                fc.send(make_frame(arb, data, timestamp=k * dt))
            nxt = min(todo[0][0] if todo else n, n)
            times = [i * dt for i in range(k, max(nxt, k + 1))]
            if lean:
                loader.run_samples(times)
            else:
                for t in times:
                    loader.sample(t)
            k += len(times)
            while (frame := fc.recv(timeout=0)) is not None:
                out.append((frame.arbitration_id, bytes(frame.data), frame.timestamp))
    finally:
        fc.shutdown()
        lb.shutdown()
    sup = loader.supervisor(P)
    return (repr(seen), out, loader.samples, loader.tx_frames, dict(loader.rx_errors),
            repr(loader.axis_state(P)), sup.latch_reason, sup.implausible,
            loader.tight_samples if lean else 0)


@settings(max_examples=40, deadline=None)
@given(script=st.lists(st.tuples(st.integers(0, 600), _COMMANDS), max_size=14),
       step_n=st.floats(-60.0, 60.0), step_at=st.integers(0, 700),
       state_every=st.sampled_from([1, 4, 32]))
def test_run_samples_is_sample_by_sample(script: list[tuple[int, Any]], step_n: float,
                                         step_at: int, state_every: int) -> None:
    """Any command sequence, any step instant (on a sample, or off the grid): the
    batched samples give the per-sample frames, observer values and final state."""
    engage = (0, ControlCommand(axis=P, request=ControlRequest.ENGAGE, mode=CommandMode.LEGACY))
    full = [engage, *script]
    pilot = Step(step_n, step_at * DMS.loader.sample_period_s * 0.999)
    lean = _loader_alone(full, pilot, 700, state_every, lean=True)
    ref = _loader_alone(full, pilot, 700, state_every, lean=False)
    assert lean[:-1] == ref[:-1]


def test_run_samples_covers_the_tight_loop() -> None:
    """The property above is not vacuous: with a command every frame (the watchdog fed)
    the samples between them run in the tight loop, which moves the stick exactly as
    the reference does."""
    script = [(0, ControlCommand(axis=P, request=ControlRequest.ENGAGE, mode=CommandMode.LEGACY)),
              *((32 * i + 1, ForceCommand(axis=P, force_n=-8.0 + 0.1 * i)) for i in range(28))]
    lean = _loader_alone(script, Step(5.0, 0.01), 900, 4, lean=True)
    ref = _loader_alone(script, Step(5.0, 0.01), 900, 4, lean=False)
    assert lean[:-1] == ref[:-1]
    assert lean[-1] > 0.6 * 900, lean[-1]  # samples in the tight loop
    assert lean[2] == 900 and lean[3] == 900 // 4  # every sample, a state every 4th
    x_end = float(lean[5].split("position_m=")[1].split(",")[0])
    assert abs(x_end) > 1e-3


# --------------------------------------------------------------------------- the map's bounds


def _bounds_reference(a00: float, a01: float, a10: float, a11: float, g0: float, g1: float,
                      k: float, c: float, n: int) -> tuple[float, ...]:
    """The held-law map's power sequence with max/abs running bounds, as first written."""
    p00, p01, p10, p11 = 1.0, 0.0, 0.0, 1.0
    s0 = s1 = 0.0
    bx0 = bx1 = bxs = bf0 = bf1 = bfs = 0.0
    for i in range(n + 1):  # the step starts and the end state
        bx0, bx1, bxs = max(bx0, abs(p00)), max(bx1, abs(p01)), max(bxs, abs(s0))
        bf0 = max(bf0, abs(k * p00 + c * p10))
        bf1 = max(bf1, abs(k * p01 + c * p11))
        bfs = max(bfs, abs(k * s0 + c * s1))
        if i == n:
            break
        p00, p01, p10, p11 = (a00 * p00 + a01 * p10, a00 * p01 + a01 * p11,
                              a10 * p00 + a11 * p10, a10 * p01 + a11 * p11)
        s0, s1 = a00 * s0 + a01 * s1 + g0, a10 * s0 + a11 * s1 + g1
    return (p00, p01, p10, p11, s0, s1, bx0, bx1, bxs, bf0, bf1, bfs)


@settings(max_examples=60, deadline=None)
@given(m=st.floats(0.2, 5.0), b=st.floats(0.0, 400.0), k=st.floats(0.0, 20000.0),
       c=st.floats(0.0, 2000.0), n=st.integers(1, 24))
def test_held_map_bounds_are_the_max_abs_ones(m: float, b: float, k: float, c: float,
                                              n: int) -> None:
    """The map's loop writes max(b, |q|) out as comparisons: the same floats."""
    from loader_rt.plant.discrete import discretise
    from loader_rt.plant.held import held_map

    step = 1e-4
    got = held_map(m, b, k, c, step, n)
    co = discretise(m, b, 0.0, step)
    g0, g1 = co[4], co[5]
    want = _bounds_reference(co[0] - g0 * k, co[1] - g0 * c, co[2] - g1 * k, co[3] - g1 * c,
                             g0, g1, k, c, n)
    assert repr(got[:6] + got[12:]) == repr(want)


@pytest.mark.parametrize(("profile", "limit"), [(THREE, 3), (THREE, 1)], ids=["3", "1"])
def test_a_full_map_cache_mid_run_changes_nothing(profile: Profile, limit: int) -> None:
    """The loader's map cache cleared whenever it is full (every few laws, between two
    axes of one sample): the same numbers as with room for every map, lean and general
    (a map is a function of its key; the cache only saves building it again)."""
    full = _closed_loop(profile, Step(20.0, 0.3), 0.6, lean=True)
    small = _same(profile, Step(20.0, 0.3), 0.6, maps_limit=limit)
    for key in full:
        assert repr(small[key]) == repr(full[key]), key
