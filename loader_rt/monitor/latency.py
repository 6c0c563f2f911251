"""Loop latency (a loader state to the feel computer's next command of its axis) and
the timing the feel computer reports of itself (``FeelTiming``), per channel."""

from __future__ import annotations

from typing import Any

from loader_rt.codec import Contract
from loader_rt.messages import FeelTiming
from loader_rt.monitor.stats import DecimatedSeries, DurationStats
from loader_rt.rates import WireContract

__all__ = ["FeelTimingStats", "LoopLatency"]


class LoopLatency:
    """Time from each axis's ``LoaderState`` frame to the next force or gradient
    command of that axis (what the feel computer took to answer it).

    Parameters
    ----------
    contract
        The DBC contract (which frame ids are states and commands of which axis).
    series_points
        Points kept of each axis's latency series (0: none).
    """

    def __init__(self, contract: WireContract, series_points: int) -> None:
        self._state_ids = {m.frame_id: m.axis.label for m in contract.messages()
                           if m.axis is not None and m.name.startswith("LoaderState")}
        self._command_ids = {m.frame_id: m.axis.label for m in contract.messages()
                             if m.axis is not None and m.name.startswith(("ForceCmd",
                                                                         "GradientCmd"))}
        self._pending_state: dict[str, float] = {}
        self.per_axis: dict[str, DurationStats] = {a: DurationStats(1.0) for a in
                                                   sorted(set(self._state_ids.values()))}
        self.overall = DurationStats(1.0)
        self.series: dict[str, DecimatedSeries] = (
            {a: DecimatedSeries(series_points) for a in self.per_axis}
            if series_points else {})

    def observe(self, frame_id: int, t: float) -> str | None:
        """Account a usable frame at ``t``; returns the axis if it is a command frame."""
        if frame_id in self._state_ids:
            self._pending_state[self._state_ids[frame_id]] = t
            return None
        axis = self._command_ids.get(frame_id)
        if axis is None:
            return None
        sent = self._pending_state.pop(axis, None)
        if sent is not None:
            latency = t - sent
            self.per_axis[axis].record(latency)
            self.overall.record(latency)
            if axis in self.series:
                self.series[axis].add(t, latency)
        return axis

    def report(self) -> dict[str, Any]:
        """Milliseconds over every axis, and per axis that had one."""
        latency: dict[str, Any] = dict(self.overall.summary_ms())
        for axis, stats in self.per_axis.items():
            if stats.count:
                latency[axis] = stats.summary_ms()
        return latency


class FeelTimingStats:
    """The feel computer's own timing frames (``FeelTiming``): wake latency and compute
    time, and its overrun and missed-frame counters unwrapped over the observation."""

    def __init__(self, contract: Contract) -> None:
        self.frames = 0
        self.latest: FeelTiming | None = None
        self._overruns_mod = contract.counter_modulus(FeelTiming, "overruns") or 64
        self._missed_mod = contract.counter_modulus(FeelTiming, "missed") or 64
        self.overruns = 0
        self.missed = 0
        self.wake_latency = DurationStats(1.0)
        self.compute = DurationStats(1.0)

    def add(self, timing: FeelTiming) -> None:
        """Account one usable FeelTiming frame."""
        self.frames += 1
        previous = self.latest
        if previous is not None:
            # cumulative counts sent modulo 2^length (DBC CounterWraps): unwrap
            self.overruns += (timing.overruns - previous.overruns) % self._overruns_mod
            self.missed += (timing.missed - previous.missed) % self._missed_mod
        self.latest = timing
        self.wake_latency.record(timing.wake_latency_us * 1e-6)
        self.compute.record(timing.compute_us * 1e-6)

    def report(self) -> dict[str, Any]:
        """The ``feel_timing`` figures of a channel report."""
        feel: dict[str, Any] = {"frames": self.frames}
        if self.latest is not None:
            latest = self.latest
            feel.update({
                "wake_latency_ms": self.wake_latency.summary_ms(),
                "compute_ms": self.compute.summary_ms(),
                "frame_counter": latest.frame_counter,
                "overruns": latest.overruns,
                "missed": latest.missed,
                "overruns_during_monitor": self.overruns,
                "missed_during_monitor": self.missed,
            })
        return feel
