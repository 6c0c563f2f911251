"""Benchmarks behind ``loader-rt bench`` (scripts, never timed tests).

Shared machines are noisy, so every figure is printed beside a baseline
measured in the same run, interleaved in short rounds so both see the same
load:

- ``scheduler``: wake latency of the timerfd scheduler against a plain
  ``asyncio.sleep`` loop on the same absolute deadlines, and CPU use of each.
- ``frame``: the whole per-frame path of the feel loop (decode the loader
  states, feel computer, encode, send) against the bus-only floor (sending
  the same number of pre-encoded frames).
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
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.runtime.clock import SimulatedClock, SleepTicker, Ticker
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.timerfd import TimerfdTicker
from loader_rt.runtime.timing import LatencyHistogram


async def bench_scheduler(rate_hz: float, seconds: float, spin_us: float = 0.0) -> dict[str, Any]:
    """Wake latency and CPU of the timerfd scheduler vs an asyncio.sleep loop."""
    period = 1.0 / rate_hz
    per_round = max(50, int(0.5 * rate_hz))
    rounds = max(1, round(seconds * rate_hz / per_round / 2))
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


def bench_frame(axes: int = 3, frames: int = 20_000) -> dict[str, Any]:
    """Cost of the whole per-frame path for ``axes`` axes vs the bus-only floor."""
    profile = load_profile("three-axis-1khz")
    chosen = tuple(Axis)[:axes]
    profile = profile.replace(axes=tuple(a for a in profile.axes if a.axis in chosen),
                              mode=CommandMode.GRADIENT)
    channel = f"loader-rt-bench-{os.getpid()}"
    cfg = BusConfig(interface="virtual", channel=channel)
    fc_bus, loader_bus, sink_bus = open_bus(cfg), open_bus(cfg), open_bus(cfg)
    try:
        loader_codec = Codec()
        clock = SimulatedClock()
        loop = FeelLoop(profile, fc_bus, clock=clock)
        full, floor = LatencyHistogram(), LatencyHistogram()
        def feed(k: int) -> None:
            for ax in chosen:
                arb, data = loader_codec.encode(
                    LoaderState(ax, 0.01 * ((k % 100) - 50) / 50, 0.1, 5.0, True,
                                CommandMode.GRADIENT, False, False)
                )
                loader_bus.send(make_frame(arb, data))

        def drain() -> list[Any]:
            while loader_bus.recv(timeout=0.0) is not None:
                pass
            sent = []
            while (msg := sink_bus.recv(timeout=0.0)) is not None:
                sent.append(msg)
            return sent

        for k in range(frames):
            feed(k)
            clock.set(k * profile.period_s)
            tick = FrameTick(k, clock.now(), clock.now(), 0)
            t0 = time.perf_counter()
            loop.frame(tick)
            full.record_s(time.perf_counter() - t0)
            sent = drain()
            # the floor: the same frames, already encoded, just sent
            t0 = time.perf_counter()
            for msg in sent:
                fc_bus.send(msg)
            floor.record_s(time.perf_counter() - t0)
            drain()
        p99 = full.percentile_us(99)
        return {
            "axes": axes,
            "frames": frames,
            "frame_us": full.summary_us(),
            "baseline_bus_only_us": floor.summary_us(),
            "ratio_to_bus_only_p50": round(full.percentile_us(50) / max(floor.percentile_us(50), 0.1), 2),
            "core_percent_at_1khz_p99": round(p99 / 1000.0 * 100, 2),
            "rx_errors": dict(loop.rx_errors),
        }
    finally:
        for b in (fc_bus, loader_bus, sink_bus):
            b.shutdown()


def run_scheduler(rate_hz: float, seconds: float, spin_us: float) -> dict[str, Any]:
    return asyncio.run(bench_scheduler(rate_hz, seconds, spin_us))
