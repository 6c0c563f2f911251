"""Frame-timing statistics kept as HDR histograms (bounded memory, exact enough).

Values are recorded in integer nanoseconds; percentiles are reported in
microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hdrh.histogram import HdrHistogram

_HIGHEST_NS = 60_000_000_000  # one minute: anything later is clamped, and counted


class LatencyHistogram:
    """An HDR histogram of durations in nanoseconds (3 significant figures).

    A value recorded again and again (a simulated clock's frames all start on time
    and take no time) is counted as a run and added in one ``record_value`` when the
    value changes or somebody reads: read it in the thread that records (the loop's
    own metrics server does).
    """

    __slots__ = ("_hdr", "_run_n", "_run_ns", "clamped")

    def __init__(self) -> None:
        self._hdr = HdrHistogram(1, _HIGHEST_NS, 3)
        self._run_ns = 0
        self._run_n = 0
        self.clamped = 0

    def record_s(self, seconds: float) -> None:
        """Record a duration given in seconds (negative values count as 0)."""
        ns = int(seconds * 1e9)
        if ns < 1:
            ns = 1
        elif ns > _HIGHEST_NS:
            ns = _HIGHEST_NS
            self.clamped += 1
        if ns == self._run_ns:
            self._run_n += 1
            return
        if self._run_n:
            self._hdr.record_value(self._run_ns, self._run_n)
        self._run_ns, self._run_n = ns, 1

    @property
    def _h(self) -> HdrHistogram:
        """The HDR histogram with every value recorded so far."""
        if self._run_n:
            self._hdr.record_value(self._run_ns, self._run_n)
            self._run_n = 0
        return self._hdr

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
        self._hdr.reset()
        self._run_n = 0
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
