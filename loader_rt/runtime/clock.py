"""Clocks and frame tickers.

A *ticker* hands the scheduler one frame at a time: ``await next_frame()``
returns the frame's grid index and its absolute deadline, after waiting for
it. Three kinds exist:

- :class:`~loader_rt.runtime.timerfd.TimerfdTicker` (Linux): a periodic
  timerfd on CLOCK_MONOTONIC registered with ``loop.add_reader``; its read
  returns the expiration count, which is how missed frames are detected.
  Optional busy-wait tail before each deadline.
- :class:`SleepTicker`: portable fallback and benchmark baseline, ``asyncio.sleep``
  to an absolute deadline (CPython's selector rounds timeouts up to 1 ms).
- :class:`SimulatedTicker`: no waiting at all; a simulated clock jumps from
  deadline to deadline and a *world* (the virtual loader) is advanced in
  between, so runs are deterministic and faster than real time.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""
        ...


class MonotonicClock:
    """CLOCK_MONOTONIC, the time base of every real-time deadline."""

    __slots__ = ()

    def now(self) -> float:
        return time.monotonic()


class SimulatedClock:
    """A clock that only moves when told to."""

    __slots__ = ("_t",)

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = start_s

    def now(self) -> float:
        return self._t

    def set(self, t_s: float) -> None:
        if t_s < self._t:
            raise ValueError(f"simulated time cannot go back ({t_s} < {self._t})")
        self._t = t_s


class Ticker(Protocol):
    clock: Clock

    def start(self, first_deadline_s: float, period_s: float) -> None: ...

    async def next_frame(self) -> tuple[int, float]: ...

    def close(self) -> None: ...


class SleepTicker:
    """Absolute-deadline ``asyncio.sleep`` ticker (portable; the benchmark baseline).

    ``spin_s`` > 0 sleeps until ``deadline - spin_s`` and busy-waits the rest.
    """

    def __init__(self, *, spin_s: float = 0.0) -> None:
        self.clock: Clock = MonotonicClock()
        self._spin_s = spin_s
        self._t0 = 0.0
        self._period = 1.0
        self._k = -1

    def start(self, first_deadline_s: float, period_s: float) -> None:
        self._t0, self._period, self._k = first_deadline_s, period_s, -1

    async def next_frame(self) -> tuple[int, float]:
        now = time.monotonic()
        # the next grid point not yet passed by more than one period
        late_k = math.floor((now - self._t0) / self._period)
        k = max(self._k + 1, late_k)
        deadline = self._t0 + k * self._period
        wait = deadline - self._spin_s - now
        if wait > 0:
            await asyncio.sleep(wait)
        while time.monotonic() < deadline:
            pass
        self._k = k
        return k, deadline

    def close(self) -> None:
        pass


class SimulatedTicker:
    """Deterministic ticker on a :class:`SimulatedClock`.

    ``advance_before(t)`` is called with each deadline before the clock jumps
    to it: the world (virtual loader) runs every event strictly before ``t``.
    """

    def __init__(
        self,
        clock: SimulatedClock | None = None,
        *,
        advance_before: Callable[[float], None] | None = None,
        yield_every: int = 64,
    ) -> None:
        self.sim_clock: SimulatedClock = clock or SimulatedClock()
        self.clock: Clock = self.sim_clock
        self._advance_before = advance_before
        self._yield_every = yield_every
        self._t0 = 0.0
        self._period = 1.0
        self._k = -1

    def start(self, first_deadline_s: float, period_s: float) -> None:
        self._t0, self._period, self._k = first_deadline_s, period_s, -1

    async def next_frame(self) -> tuple[int, float]:
        # a frame that ran long (the clock moved past the next grid points)
        # resumes on the grid, skipping what passed, exactly like the real tickers
        late_k = math.floor((self.sim_clock.now() - self._t0) / self._period)
        self._k = max(self._k + 1, late_k)
        deadline = self._t0 + self._k * self._period
        if self._advance_before is not None:
            self._advance_before(deadline)
        self.sim_clock.set(max(deadline, self.sim_clock.now()))
        if self._k % self._yield_every == 0:
            await asyncio.sleep(0)  # let signal handlers and other tasks run
        return self._k, deadline

    def close(self) -> None:
        pass
