"""Frame-timing statistics kept as HDR histograms (bounded memory, exact enough).

Values are recorded in integer nanoseconds; percentiles are reported in
microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hdrh.histogram import HdrHistogram

_HIGHEST_NS = 60_000_000_000  # one minute: anything later is clamped, and counted


class LatencyHistogram:
    """An HDR histogram of durations in nanoseconds (3 significant figures)."""

    __slots__ = ("_h", "clamped")

    def __init__(self) -> None:
        self._h = HdrHistogram(1, _HIGHEST_NS, 3)
        self.clamped = 0

    def record_s(self, seconds: float) -> None:
        """Record a duration given in seconds (negative values count as 0)."""
        ns = int(seconds * 1e9)
        if ns < 1:
            ns = 1
        elif ns > _HIGHEST_NS:
            ns = _HIGHEST_NS
            self.clamped += 1
        self._h.record_value(ns)

    @property
    def count(self) -> int:
        return int(self._h.get_total_count())

    def percentile_us(self, percentile: float) -> float:
        """The value at ``percentile`` (0-100) in microseconds; 0 when empty."""
        if not self.count:
            return 0.0
        return float(self._h.get_value_at_percentile(percentile)) / 1000.0

    def max_us(self) -> float:
        return float(self._h.get_max_value()) / 1000.0 if self.count else 0.0

    def summary_us(self) -> dict[str, float]:
        """``{"p50", "p99", "p999", "max"}`` in microseconds, rounded to 0.1 us."""
        return {
            "p50": round(self.percentile_us(50.0), 1),
            "p99": round(self.percentile_us(99.0), 1),
            "p999": round(self.percentile_us(99.9), 1),
            "max": round(self.max_us(), 1),
        }

    def reset(self) -> None:
        self._h.reset()
        self.clamped = 0


@dataclass
class FrameStats:
    """What the scheduler measures on every frame."""

    frames: int = 0
    overruns: int = 0
    """Frames whose work ran past the next frame's deadline."""
    missed: int = 0
    """Grid frames that never ran because the process woke too late."""
    wake_latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    """Actual frame start minus its deadline."""
    compute: LatencyHistogram = field(default_factory=LatencyHistogram)
    """Time spent in the frame's work."""
    last_wake_latency_s: float = 0.0
    last_compute_s: float = 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            "frames": self.frames,
            "overruns": self.overruns,
            "missed": self.missed,
            "wake_latency_us": self.wake_latency.summary_us(),
            "compute_us": self.compute.summary_us(),
        }
