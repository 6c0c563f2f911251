"""Frame scheduler: absolute deadlines, overrun and missed-frame accounting."""

from __future__ import annotations

import asyncio
import time

import pytest
from hdrh.histogram import HdrHistogram
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker, SleepTicker
from loader_rt.runtime.scheduler import FrameScheduler, FrameTick
from loader_rt.runtime.timerfd import TimerfdTicker, available
from loader_rt.runtime.timing import LatencyHistogram


@pytest.mark.asyncio
async def test_simulated_frames_on_exact_grid_without_drift() -> None:
    period = 1 / 32
    seen: list[FrameTick] = []
    before: list[float] = []
    ticker = SimulatedTicker(advance_before=before.append)
    sched = FrameScheduler(period, ticker)
    stats = await sched.run(seen.append, max_frames=100_000, start_delay_s=0.0)
    assert stats.frames == 100_000
    # deadlines are t0 + k T computed absolutely: no accumulated error after ~52 min
    assert seen[-1].deadline_s == 99_999 * period
    assert all(t.start_s == t.deadline_s for t in seen)
    assert before[:3] == [0.0, period, 2 * period]
    assert stats.missed == 0 and stats.overruns == 0


@pytest.mark.asyncio
async def test_overrun_counted_and_next_frame_back_on_grid() -> None:
    period = 0.01
    clock = SimulatedClock()
    ticker = SimulatedTicker(clock)
    sched = FrameScheduler(period, ticker)
    seen: list[FrameTick] = []

    def frame(tick: FrameTick) -> None:
        seen.append(tick)
        if tick.index == 5:  # this frame's work takes 2.5 periods
            clock.set(tick.deadline_s + 2.5 * period)

    stats = await sched.run(frame, max_frames=10, start_delay_s=0.0)
    assert stats.overruns == 1
    # frames 6 and 7 passed while frame 5 ran: counted missed, no catch-up burst
    assert [t.index for t in seen] == [0, 1, 2, 3, 4, 5, 7, 8, 9, 10]
    assert stats.missed == 1
    assert seen[6].missed_before == 1
    # frame 7 starts late (its deadline passed during the overrun), then on time again
    assert seen[6].start_s == pytest.approx(5 * period + 2.5 * period)
    assert seen[7].start_s == seen[7].deadline_s


@pytest.mark.skipif(not available(), reason="timerfd needs Linux")
@pytest.mark.asyncio
async def test_timerfd_expiration_count_detects_missed_frames() -> None:
    period = 0.002
    sched = FrameScheduler(period, TimerfdTicker())
    seen: list[FrameTick] = []

    blocked: list[int] = []

    def frame(tick: FrameTick) -> None:
        seen.append(tick)
        if tick.index >= 3 and not blocked:  # (a loaded machine may skip frame 3 itself)
            blocked.append(tick.index)
            end = time.monotonic() + 4 * period  # block the loop: timer keeps expiring
            while time.monotonic() < end:
                pass

    stats = await sched.run(frame, max_frames=8)
    indices = [t.index for t in seen]
    assert stats.missed >= 2, indices  # at least 3 expirations piled up
    assert stats.overruns >= 1
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    # every frame started at or after its own deadline
    assert all(t.start_s >= t.deadline_s for t in seen)


@pytest.mark.asyncio
async def test_stop_event_ends_the_run() -> None:
    stop = asyncio.Event()
    sched = FrameScheduler(0.001, SleepTicker())

    calls: list[int] = []

    def frame(tick: FrameTick) -> None:
        calls.append(tick.index)
        if len(calls) >= 5:  # count calls, not grid indices: a loaded machine may skip some
            stop.set()

    stats = await sched.run(frame, stop=stop, max_frames=1000)
    assert stats.frames == 5


@given(st.lists(st.sampled_from([0.0, -1.0, 2e-6, 2e-6 + 1e-12, 5e-5, 1e-3, 61.0, 120.0]),
                max_size=60),
       st.integers(0, 60))
def test_latency_histogram_runs_count_as_single_records(values: list[float], read_at: int) -> None:
    """Repeated values are kept as a run and added at once; whenever it is read (even in
    the middle), the histogram equals one ``record_value`` per recorded duration."""
    hist = LatencyHistogram()
    reference = HdrHistogram(1, 60_000_000_000, 3)
    for i, seconds in enumerate(values):
        if i == read_at:
            assert hist.count == reference.get_total_count()
        hist.record_s(seconds)
        reference.record_value(min(max(int(seconds * 1e9), 1), 60_000_000_000))
    assert hist.count == reference.get_total_count()
    assert list(hist._h.counts) == list(reference.counts)
    assert hist.max_us() == (reference.get_max_value() / 1000.0 if values else 0.0)
    assert hist.clamped == sum(1 for s in values if s > 60.0)
    hist.reset()
    assert hist.count == 0
    hist.record_s(values[-1] if values else 0.0)
    assert hist.count == 1


@pytest.mark.asyncio
async def test_after_runs_once_at_the_deadline_after_the_last_frame() -> None:
    """A clean end: ``after`` at the next grid point (the world advanced to it first), so
    what the last frame queued goes out on the frame grid; an end by an exception: not."""
    period = 1 / 32
    before: list[float] = []
    ticker = SimulatedTicker(advance_before=before.append)
    sched = FrameScheduler(period, ticker)
    seen: list[FrameTick] = []
    after: list[float] = []
    stats = await sched.run(seen.append, max_frames=10, start_delay_s=0.0, after=after.append)
    assert stats.frames == 10 and after == [10 * period]
    assert before[-1] == 10 * period and ticker.clock.now() == 10 * period

    def boom(tick: FrameTick) -> None:
        raise RuntimeError("frame failed")

    after.clear()
    with pytest.raises(RuntimeError):
        await FrameScheduler(period, SimulatedTicker()).run(boom, max_frames=3,
                                                            after=after.append)
    assert after == []
