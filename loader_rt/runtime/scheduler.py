"""The fixed-period frame scheduler.

Frames are scheduled on absolute monotonic deadlines ``t0 + k T`` (never
``sleep(T)`` in a loop), so error does not accumulate over hours. Every
frame records its wake latency (actual start minus deadline) and compute
time. A frame whose work runs past the next deadline is an *overrun*; the
next frame then starts at once, on its own grid point, without a burst of
catch-up frames; grid points that passed entirely are counted as *missed*.
"""

from __future__ import annotations

import asyncio
import gc
from collections.abc import Callable
from dataclasses import dataclass

from loader_rt.runtime.clock import Ticker
from loader_rt.runtime.timing import FrameStats


@dataclass(frozen=True, slots=True)
class FrameTick:
    """The frame being run."""

    index: int
    """Grid index k of this frame (deadline = t0 + k T)."""
    deadline_s: float
    start_s: float
    """When the frame's work started (>= deadline)."""
    missed_before: int
    """Grid frames skipped just before this one."""


FrameFunc = Callable[[FrameTick], None]


class FrameScheduler:
    """Run ``frame(tick)`` every ``period_s`` on a :class:`Ticker`.

    Parameters
    ----------
    period_s
        The frame period T.
    ticker
        Where frames come from: timerfd, sleep, or simulated.
    idle_gc
        With automatic garbage collection disabled (see ``runtime.rt``), run a
        young-generation collection after a frame when at least this fraction
        of the period is left, so collection never lands on the frame path.
        ``None`` leaves the garbage collector alone.
    """

    def __init__(self, period_s: float, ticker: Ticker, *, idle_gc: float | None = None) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.period_s = period_s
        self.ticker = ticker
        self.stats = FrameStats()
        self._idle_gc = idle_gc
        self._last_index = -1

    async def run(
        self,
        frame: FrameFunc,
        *,
        stop: asyncio.Event | None = None,
        max_frames: int | None = None,
        start_delay_s: float | None = None,
        after: Callable[[float], None] | None = None,
    ) -> FrameStats:
        """Run frames until ``stop`` is set or ``max_frames`` frames have run; then, on a
        clean end, ``after`` at the next deadline (what the last frame queued goes out
        on the frame grid, as every frame's commands do)."""
        clock = self.ticker.clock
        period = self.period_s
        delay = period if start_delay_s is None else start_delay_s
        self.ticker.start(clock.now() + delay, period)
        stats = self.stats
        try:
            while not (stop is not None and stop.is_set()):
                if max_frames is not None and stats.frames >= max_frames:
                    break
                index, deadline = await self.ticker.next_frame()
                start = clock.now()
                missed = index - self._last_index - 1 if self._last_index >= 0 else 0
                self._last_index = index
                if missed > 0:
                    stats.missed += missed
                tick = FrameTick(index, deadline, start, max(missed, 0))
                frame(tick)
                end = clock.now()
                latency = start - deadline
                compute = end - start
                stats.frames += 1
                stats.last_wake_latency_s = latency
                stats.last_compute_s = compute
                stats.wake_latency.record_s(latency)
                stats.compute.record_s(compute)
                if end > deadline + period:
                    stats.overruns += 1
                elif self._idle_gc is not None and (deadline + period - end) > self._idle_gc * period:
                    gc.collect(0)
            if after is not None:
                _, deadline = await self.ticker.next_frame()
                after(deadline)
        finally:
            self.ticker.close()
        return stats
