"""Safety paths of the feel loop against the real virtual loader, in lockstep:
lost loader state, garbage frames, a latched loader fault and its re-arm,
and a bumpless mode switch."""

from __future__ import annotations

import asyncio
import itertools
import random
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from loader_rt.bus import Bus, make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, Profile, load_profile
from loader_rt.feel.supervision import EventKind
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ForceCommand,
    GradientCommand,
    LoaderState,
)
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Step
from loader_rt.plant.process import Halt
from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker
from loader_rt.runtime.daemon import RunOptions
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.sim import SimWorld

_ids = itertools.count()


@dataclass
class Rig:
    profile: Profile
    clock: SimulatedClock
    loader: VirtualLoader
    world: SimWorld
    loop: FeelLoop
    sched: FrameScheduler
    inject: Bus
    buses: list[Bus]

    def run(self, seconds: float, hook: Callable[[FrameTick], None] | None = None) -> None:
        def frame(tick: FrameTick) -> None:
            self.loop.frame(tick)
            if hook is not None:
                hook(tick)

        frames = round(seconds / self.profile.period_s)
        asyncio.run(self.sched.run(frame, max_frames=frames, start_delay_s=0.0))

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


def make_rig(profile: Profile, pilot: object = None, *, rearm_after_s: float = 0.5,
             loader_filters: list[dict[str, int]] | None = None) -> Rig:
    cfg = BusConfig(interface="virtual", channel=f"safety-{next(_ids)}")
    buses = [open_bus(cfg) for _ in range(3)]
    if loader_filters is not None:  # a loader whose acceptance filter passes only these ids
        buses[1].set_filters(loader_filters)
    clock = SimulatedClock()
    pilots = {a.axis: pilot for a in profile.axes} if pilot is not None else None
    loader = VirtualLoader(profile, buses[1], pilot=pilots)  # type: ignore[arg-type]
    world = SimWorld(loader, clock)
    ticker = SimulatedTicker(clock, advance_before=world.advance_before)
    sched = FrameScheduler(profile.period_s, ticker)
    loop = FeelLoop(profile, buses[0], clock=ticker.clock, stats=sched.stats,
                    after_publish=world.advance_to, rearm_after_s=rearm_after_s)
    return Rig(profile, clock, loader, world, loop, sched, buses[2], buses)


@pytest.fixture
def dms() -> Profile:
    return load_profile("dms-pitch")


def test_lost_loader_state_gives_safe_command_then_recovers(dms: Profile) -> None:
    rig = make_rig(dms, Step(20.0, 0.5))
    rig.loader.halt = Halt(1.0, 1.4)  # the loader goes silent for 0.4 s
    seen: dict[float, str] = {}
    rig.run(3.0, hook=lambda tick: seen.__setitem__(tick.deadline_s, rig.loop.phases()["pitch"]))
    try:
        safe_times = [t for t, p in seen.items() if p == "safe"]
        assert safe_times, "the feel computer never went safe"
        # detected within the state timeout plus one frame
        assert min(safe_times) <= 1.0 + dms.state_timeout_s + 2 * dms.period_s
        assert max(safe_times) < 1.4 + 0.5 + 2 * dms.period_s  # recovered after re-arm hold
        assert seen[max(seen)] == "running"
        kinds = rig.loop.events.kinds()
        assert EventKind.STATE_LOST in kinds
        assert kinds.count(EventKind.ENGAGE_SENT) == 2
    finally:
        rig.close()


def test_safe_command_is_the_soft_centring_gradient(dms: Profile) -> None:
    rig = make_rig(dms, Step(20.0, 0.5))
    codec = Codec()
    sent: list[GradientCommand] = []
    rig.loader.halt = Halt(1.0, 1.5)

    def heard(tick: FrameTick) -> None:
        while (f := rig.inject.recv(timeout=0.0)) is not None:
            try:
                msg = codec.decode(f.arbitration_id, bytes(f.data))
            except Exception:
                continue
            if isinstance(msg, GradientCommand):
                sent.append(msg)

    rig.run(1.4, hook=heard)
    try:
        assert sent, "no gradient command while the loader state was lost"
        lc = dms.loader
        assert sent[-1].gradient_n_per_m == pytest.approx(lc.safe_gradient_n_per_m, abs=1)
        assert sent[-1].damping_n_s_per_m == pytest.approx(lc.safe_damping_n_s_per_m, abs=0.5)
        # continuity: the first safe command carries the force being rendered, faded out
        assert abs(sent[0].offset_force_n) > 5.0
        assert abs(sent[-1].offset_force_n) < abs(sent[0].offset_force_n)
    finally:
        rig.close()


def test_garbage_frames_are_counted_and_change_nothing(dms: Profile) -> None:
    codec = Codec()
    state_id = codec.frame_id(LoaderState, Axis.PITCH)
    rng = random.Random(7)
    injected = {"crc": 0, "unknown_id": 0, "length": 0}

    def garbage(tick: FrameTick) -> None:
        if tick.index >= round(2.0 / dms.period_s) - 1:
            return  # the last frame's garbage would never be read
        data = bytes(rng.randrange(256) for _ in range(8))
        if codec.inspect(state_id, data).crc_ok:
            return  # a random frame that happens to pass the CRC is not garbage to E2E
        rig.inject.send(make_frame(state_id, data))
        injected["crc"] += 1
        rig.inject.send(make_frame(0x7F0, data))
        injected["unknown_id"] += 1
        rig.inject.send(make_frame(state_id, data[:3]))
        injected["length"] += 1

    # the loader's acceptance filter passes its command ids only, so the garbage on its
    # state id reaches the feel computer alone (without it, see the next test)
    commands = [{"can_id": codec.frame_id(kind, Axis.PITCH), "can_mask": 0x7FF}
                for kind in (ForceCommand, GradientCommand, CentreCommand, ControlCommand)]
    clean = make_rig(dms, Step(20.0, 1.0), loader_filters=commands)
    clean.run(2.0)
    rig = make_rig(dms, Step(20.0, 1.0), loader_filters=commands)
    rig.run(2.0, hook=garbage)
    try:
        errors = dict(rig.loop.rx_errors)
        # a random payload fails either the CRC or, first, the P01 counter (15 is invalid)
        assert errors.pop("crc", 0) + errors.pop("counter", 0) == injected.pop("crc")
        assert errors == injected
        assert rig.loop.phases() == {"pitch": "running"}
        x_clean = clean.loop.axes[Axis.PITCH].trace.position_m
        x_dirty = rig.loop.axes[Axis.PITCH].trace.position_m
        assert x_dirty == x_clean  # the loop saw exactly the same valid states
    finally:
        rig.close()
        clean.close()


def test_a_frame_on_the_loaders_own_state_id_latches_it(dms: Profile) -> None:
    """The contract: a loader that sees a frame on its own state id has a second sender
    on the bus: it latches its fault at once; the feel computer follows it to safe."""
    codec = Codec()
    state_id = codec.frame_id(LoaderState, Axis.PITCH)
    rig = make_rig(dms, Step(20.0, 1.0))

    def hook(tick: FrameTick) -> None:
        if abs(tick.deadline_s - 1.5) < 1e-9:
            rig.inject.send(make_frame(state_id, bytes(8)))

    phases: dict[float, str] = {}
    reasons: set[str] = set()

    def record(tick: FrameTick) -> None:
        hook(tick)
        phases[tick.deadline_s] = rig.loop.phases()["pitch"]
        reasons.add(rig.loader.supervisor(Axis.PITCH).latch_reason)

    rig.run(2.5, hook=record)
    try:
        assert "second sender on LoaderState_Pitch" in reasons
        assert rig.loader.foreign_frames == 1
        assert phases[1.5] == "running"
        safe = [t for t, p in phases.items() if p == "safe"]
        assert safe and min(safe) <= 1.5 + 3 * dms.period_s
        assert EventKind.LOADER_LATCHED in rig.loop.events.kinds()
    finally:
        rig.close()


def test_loader_fault_latches_then_rearm_recovers(dms: Profile) -> None:
    rig = make_rig(dms, Step(20.0, 0.5), rearm_after_s=0.3)
    codec = Codec()
    force_id = codec.frame_id(ForceCommand, Axis.PITCH)
    _, good = codec.encode(ForceCommand(Axis.PITCH, 1.0))
    bad = bytes([good[0] ^ 0xFF]) + good[1:]

    def hook(tick: FrameTick) -> None:
        if abs(tick.deadline_s - 1.0) < 1e-9:  # a burst of corrupted commands to the loader
            for _ in range(dms.loader.e2e_failure_limit + 1):
                rig.inject.send(make_frame(force_id, bad))

    phases: list[tuple[float, str, bool]] = []

    def record(tick: FrameTick) -> None:
        hook(tick)
        st = rig.loop.axes[Axis.PITCH].state
        phases.append((tick.deadline_s, rig.loop.phases()["pitch"],
                       bool(st and st.watchdog_latched)))

    rig.run(3.0, hook=record)
    try:
        latched = [t for t, _, w in phases if w]
        assert latched, "the loader never latched"
        assert min(latched) == pytest.approx(1.0 + dms.period_s, abs=2 * dms.period_s)
        assert any(p == "safe" for _, p, _ in phases)
        assert EventKind.REARM_SENT in rig.loop.events.kinds()
        assert phases[-1][1] == "running" and not phases[-1][2]
    finally:
        rig.close()


def test_mode_switch_while_engaged_is_bumpless() -> None:
    base = load_profile("three-axis-1khz")
    profile = base.replace(axes=(base.axis(Axis.PITCH),), mode=CommandMode.LEGACY)
    profile = profile.replace_axes(hardware_damping_n_s_per_m=20.0)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=2.5, pilot="sine:10@1.0",
                         switch_mode_at_s=1.6)
    from loader_rt.runtime.daemon import Daemon

    daemon = Daemon(profile, options, say=lambda text: None)
    summary = asyncio.run(daemon.run())
    assert summary["mode"] == "gradient"
    assert daemon.world is not None
    tr = daemon.world.traces[Axis.PITCH]
    jumps = [(t, abs(b - a)) for t, (a, b) in
             zip(tr.time_s[1:], itertools.pairwise(tr.force_n), strict=False)]
    around = [j for t, j in jumps if 1.55 <= t <= 1.75]
    before = [j for t, j in jumps if 1.1 <= t <= 1.5]
    # without blending the switch would step the force by b v ~ 2 N at this velocity
    assert max(around) < 3 * max(before) + 0.05
