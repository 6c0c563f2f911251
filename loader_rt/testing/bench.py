"""Benchmarks behind ``loader-rt bench`` (scripts, never timed tests).

Shared machines are noisy, so every figure is printed beside a baseline
measured in the same run, interleaved in short rounds so both see the same
load:

- ``scheduler``: wake latency of the timerfd scheduler against a plain
  ``asyncio.sleep`` loop on the same absolute deadlines, and CPU use of each.
- ``frame``: the whole per-frame path of the feel loop (decode the loader
  states, feel computer, encode, send) against the bus-only floor (sending
  the same number of pre-encoded frames), on the in-process bus and on
  python-can's ``virtual`` bus side by side.
- ``sim``: the simulated world's speed (simulated seconds per wall second) of
  whole ``loader-rt run --sim`` runs of built-in profiles, on the in-process bus
  and on python-can's ``virtual`` bus, alternating.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable
from typing import Any

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.runtime.clock import SimulatedClock, SleepTicker, Ticker
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.timerfd import TimerfdTicker
from loader_rt.runtime.timing import LatencyHistogram

MAX_SECONDS = 3600.0
MIN_FRAMES = 20
MAX_RATE_HZ = 100_000.0
SIM_INTERFACES = ("loader-rt-inproc", "virtual")
SIM_PROFILES = ("dms-pitch", "f5e-pitch", "three-axis-1khz")


def check_scheduler_args(rate_hz: float, seconds: float) -> None:
    """``ConfigError`` unless the benchmark is bounded: at most an hour, a rate the
    timers can run, and enough frames for each of the two tickers."""
    if not 0.0 < seconds <= MAX_SECONDS:
        raise ConfigError(f"--seconds must be in (0, {MAX_SECONDS:g}], got {seconds:g}")
    if not 0.0 < rate_hz <= MAX_RATE_HZ:
        raise ConfigError(f"--rate must be in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz:g}")
    frames = seconds * rate_hz
    if frames < 2 * MIN_FRAMES:
        raise ConfigError(
            f"--rate {rate_hz:g} Hz for --seconds {seconds:g} gives {frames:g} frames; "
            f"at least {2 * MIN_FRAMES} are needed ({MIN_FRAMES} per ticker): raise either")


async def bench_scheduler(rate_hz: float, seconds: float, spin_us: float = 0.0) -> dict[str, Any]:
    """Wake latency and CPU of the timerfd scheduler vs an asyncio.sleep loop.

    ``seconds`` is the total wall time (half per ticker, in rounds of at most
    half a second of frames); see :func:`check_scheduler_args` for the bounds.
    """
    check_scheduler_args(rate_hz, seconds)
    period = 1.0 / rate_hz
    per_kind = max(MIN_FRAMES, round(seconds * rate_hz / 2))
    per_round = min(per_kind, max(MIN_FRAMES, int(0.5 * rate_hz)))
    rounds = max(1, round(per_kind / per_round))
    results: dict[str, dict[str, Any]] = {}
    kinds: dict[str, Callable[[], Ticker]] = {
        "timerfd": lambda: TimerfdTicker(spin_s=spin_us * 1e-6),
        "baseline_asyncio_sleep": lambda: SleepTicker(),
    }
    hists = {k: LatencyHistogram() for k in kinds}
    cpu = dict.fromkeys(kinds, 0.0)
    wall = dict.fromkeys(kinds, 0.0)
    missed = dict.fromkeys(kinds, 0)
    for _ in range(rounds):
        for name, make in kinds.items():
            sched = FrameScheduler(period, make())
            lat = hists[name]

            def frame(tick: FrameTick, lat: LatencyHistogram = lat) -> None:
                lat.record_s(tick.start_s - tick.deadline_s)

            c0, w0 = time.process_time(), time.monotonic()
            stats = await sched.run(frame, max_frames=per_round)
            cpu[name] += time.process_time() - c0
            wall[name] += time.monotonic() - w0
            missed[name] += stats.missed
    for name in kinds:
        results[name] = {
            "wake_latency_us": hists[name].summary_us(),
            "missed": missed[name],
            "cpu_percent": round(100.0 * cpu[name] / wall[name], 1) if wall[name] else 0.0,
            "frames": hists[name].count,
        }
    main = results["timerfd"]
    base = results["baseline_asyncio_sleep"]
    p99 = main["wake_latency_us"]["p99"] or 0.1
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "spin_us": spin_us,
        "cpus": os.cpu_count(),
        **main,
        "baseline_asyncio_sleep": base,
        "p99_improvement": round(base["wake_latency_us"]["p99"] / p99, 2),
    }


class _FramePath:
    """The feel loop's per-frame path on one bus, with its bus-only floor."""

    def __init__(self, interface: str, axes: int) -> None:
        profile = load_profile("three-axis-1khz")
        self.chosen = tuple(Axis)[:axes]
        self.profile = profile.replace(
            axes=tuple(a for a in profile.axes if a.axis in self.chosen), mode=CommandMode.GRADIENT)
        cfg = BusConfig(interface=interface, channel=f"loader-rt-bench-{os.getpid()}-{interface}")
        self.buses = [open_bus(cfg) for _ in range(3)]
        self.fc_bus, self.loader_bus, self.sink_bus = self.buses
        self.loader_codec = Codec()
        self.clock = SimulatedClock()
        self.loop = FeelLoop(self.profile, self.fc_bus, clock=self.clock)
        self.full, self.floor = LatencyHistogram(), LatencyHistogram()

    def _drain(self) -> list[Any]:
        while self.loader_bus.recv(timeout=0.0) is not None:
            pass
        sent = []
        while (msg := self.sink_bus.recv(timeout=0.0)) is not None:
            sent.append(msg)
        return sent

    def frame(self, k: int) -> None:
        for ax in self.chosen:
            arb, data = self.loader_codec.encode(
                LoaderState(ax, 0.01 * ((k % 100) - 50) / 50, 0.1, 5.0, True,
                            CommandMode.GRADIENT, False, False))
            self.loader_bus.send(make_frame(arb, data))
        self.clock.set(k * self.profile.period_s)
        tick = FrameTick(k, self.clock.now(), self.clock.now(), 0)
        t0 = time.perf_counter()
        self.loop.frame(tick)
        self.full.record_s(time.perf_counter() - t0)
        sent = self._drain()
        # the floor: the same frames, already encoded, just sent
        t0 = time.perf_counter()
        for msg in sent:
            self.fc_bus.send(msg)
        self.floor.record_s(time.perf_counter() - t0)
        self._drain()

    def result(self) -> dict[str, Any]:
        full, floor = self.full, self.floor
        return {
            "frame_us": full.summary_us(),
            "baseline_bus_only_us": floor.summary_us(),
            "ratio_to_bus_only_p50": round(
                full.percentile_us(50) / max(floor.percentile_us(50), 0.1), 2),
            "core_percent_at_1khz_p99": round(full.percentile_us(99) / 1000.0 * 100, 2),
            "rx_errors": dict(self.loop.rx_errors),
        }

    def close(self) -> None:
        for bus in self.buses:
            bus.shutdown()


def bench_frame(axes: int = 3, frames: int = 20_000) -> dict[str, Any]:
    """Cost of the whole per-frame path for ``axes`` axes vs the bus-only floor,
    on the in-process bus (the headline) and on python-can's ``virtual`` bus,
    frame by frame alternately so both see the same machine load."""
    if not 1 <= frames <= 10_000_000:
        raise ConfigError(f"--frames must be 1..10000000, got {frames}")
    paths = {i: _FramePath(i, axes) for i in SIM_INTERFACES}
    try:
        for k in range(frames):
            for path in paths.values():
                path.frame(k)
        main, virtual = (paths[i].result() for i in SIM_INTERFACES)
    finally:
        for path in paths.values():
            path.close()
    return {
        "axes": axes,
        "frames": frames,
        **main,
        "virtual": virtual,
        "virtual_over_inproc_p50": round(
            virtual["frame_us"]["p50"] / max(main["frame_us"]["p50"], 0.1), 2),
    }


def _sim_once(profile_name: str, interface: str, duration_s: float) -> tuple[float, float, int]:
    """One ``run --sim`` (simulated clock, step input): (wall s, simulated s, loader samples)."""
    from loader_rt.runtime.daemon import Daemon, RunOptions  # not needed by the other benches

    profile = load_profile(profile_name)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=duration_s, pilot="step:20",
                         sim_interface=interface)
    daemon = Daemon(profile, options, say=lambda text: None)
    t0 = time.perf_counter()
    summary = asyncio.run(daemon.run())
    wall = time.perf_counter() - t0
    simulated = summary["frames"] * profile.period_s
    samples = daemon.world.loader.samples if daemon.world is not None else 0
    return wall, simulated, samples


def bench_sim(profiles: tuple[str, ...] = SIM_PROFILES, seconds: float = 5.0,
              rounds: int = 3) -> dict[str, Any]:
    """Simulated-clock speed (multiple of real time) of whole simulated runs.

    After one unmeasured warm-up run of each profile on each bus (lazy imports,
    first-use caches), each round runs every profile once on each bus (in-process
    first, then ``virtual``); the best round counts (the least disturbed by other
    jobs), the median is reported beside it. Wall time covers the whole
    :meth:`Daemon.run`: buses, the stability guard, the frame loop, the summary.
    """
    if not 0.0 < seconds <= MAX_SECONDS:
        raise ConfigError(f"--seconds must be in (0, {MAX_SECONDS:g}], got {seconds:g}")
    if not 1 <= rounds <= 100:
        raise ConfigError(f"--rounds must be 1..100, got {rounds}")
    results: dict[str, Any] = {}
    for name in profiles:
        load_profile(name)  # unknown names fail before anything runs
    for name in profiles:
        for interface in SIM_INTERFACES:  # warm-up (as hyperfine's): first-use costs
            _sim_once(name, interface, min(seconds, 1.0))
        speeds: dict[str, list[float]] = {i: [] for i in SIM_INTERFACES}
        per_sample: dict[str, list[float]] = {i: [] for i in SIM_INTERFACES}
        simulated = 0.0
        for _ in range(rounds):
            for interface in SIM_INTERFACES:
                wall, simulated, samples = _sim_once(name, interface, seconds)
                speeds[interface].append(simulated / wall)
                per_sample[interface].append(wall / max(samples, 1) * 1e6)
        row: dict[str, Any] = {"simulated_s": round(simulated, 3)}
        for interface in SIM_INTERFACES:
            v = sorted(speeds[interface])
            row[interface] = {
                "x_real_time": round(v[-1], 1),
                "x_real_time_median": round(v[len(v) // 2], 1),
                "us_per_loader_sample": round(min(per_sample[interface]), 1),
            }
        row["inproc_over_virtual"] = round(
            row["loader-rt-inproc"]["x_real_time"] / row["virtual"]["x_real_time"], 2)
        results[name] = row
    return {"seconds": seconds, "rounds": rounds, "cpus": os.cpu_count(), "profiles": results}


def run_scheduler(rate_hz: float, seconds: float, spin_us: float) -> dict[str, Any]:
    return asyncio.run(bench_scheduler(rate_hz, seconds, spin_us))
