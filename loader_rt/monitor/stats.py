"""Bounded-memory timing statistics: HDR histograms, recent events, decimated series.

Durations are recorded in integer microseconds into an HDR histogram with 3
significant digits (values up to 2048 us are exact, above that the resolution
is 0.1 %), so hours of 1 kHz traffic cost a fixed ~130 kB per histogram
instead of an unbounded list. Minimum, maximum and mean are kept exactly
beside the histogram.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from hdrh.histogram import HdrHistogram

__all__ = ["ChannelEvents", "DecimatedSeries", "DurationStats", "Event", "EventLog"]

_US = 1e6


class DurationStats:
    """Percentiles of a duration (seconds in, seconds or milliseconds out).

    Parameters
    ----------
    highest_s
        Longest duration the histogram resolves; longer values are recorded at
        this value and counted in :attr:`clamped` (the exact maximum is kept).
    """

    def __init__(self, highest_s: float = 60.0) -> None:
        self._highest_us = max(2, int(highest_s * _US))
        self._hist = HdrHistogram(1, self._highest_us, 3)
        self.count = 0
        self.clamped = 0
        self.negative = 0
        self.min_s = math.inf
        self.max_s = -math.inf
        self._sum_s = 0.0
        self._cache: tuple[int, dict[float, float]] | None = None

    def record(self, value_s: float) -> None:
        """Record one duration in seconds (negative values are counted, not recorded)."""
        if value_s < 0:
            self.negative += 1
            return
        us = round(value_s * _US)
        if us > self._highest_us:
            us = self._highest_us
            self.clamped += 1
        self._hist.record_value(us)
        self.count += 1
        self._sum_s += value_s
        self.min_s = min(self.min_s, value_s)
        self.max_s = max(self.max_s, value_s)

    @property
    def mean_s(self) -> float:
        """Exact mean of the recorded values (NaN if none)."""
        return self._sum_s / self.count if self.count else math.nan

    def percentiles_s(self, percentiles: Iterable[float] = (50.0, 99.0)) -> dict[float, float]:
        """Values at the given percentiles, in seconds (NaN if nothing recorded).

        Computed with one vectorised pass over the histogram's counts (the
        pure-Python ``get_percentile_to_value_dict`` walks every bucket) and
        cached until the next record.
        """
        wanted = tuple(sorted(set(percentiles)))
        if not self.count:
            return dict.fromkeys(wanted, math.nan)
        if self._cache and self._cache[0] == self.count and all(
            p in self._cache[1] for p in wanted
        ):
            return {p: self._cache[1][p] for p in wanted}
        result = self._percentiles_us(wanted)
        # a bucket's value is its highest equivalent; the exact extremes bound it
        out = {p: min(max(result[p] / _US, self.min_s), self.max_s) for p in wanted}
        self._cache = (self.count, out)
        return out

    def _percentiles_us(self, wanted: tuple[float, ...]) -> dict[float, int]:
        hist = self._hist
        try:
            counts = np.frombuffer(hist.counts, dtype=np.int64, count=hist.counts_len)
        except (TypeError, ValueError, AttributeError):
            return {p: int(v) for p, v in hist.get_percentile_to_value_dict(list(wanted)).items()}
        cumulative = np.cumsum(counts)
        total = int(cumulative[-1])
        out: dict[float, int] = {}
        for p in wanted:
            target = max(1, math.ceil(p / 100.0 * total))
            index = int(np.searchsorted(cumulative, target, side="left"))
            value = hist.get_value_from_index(index)
            equivalent = (
                hist.get_highest_equivalent_value(value) if p else
                hist.get_lowest_equivalent_value(value)
            )
            out[p] = int(equivalent)
        return out

    def _recorded_us(self) -> list[tuple[int, int]]:
        """``(value_us, count)`` of every non-empty bucket (vectorised scan)."""
        hist = self._hist
        try:
            counts = np.frombuffer(hist.counts, dtype=np.int64, count=hist.counts_len)
        except (TypeError, ValueError, AttributeError):
            return [(item.value_iterated_to, item.count_added_in_this_iter_step)
                    for item in hist.get_recorded_iterator()]
        return [(int(hist.get_value_from_index(int(i))), int(counts[i]))
                for i in np.flatnonzero(counts)]

    def summary_ms(self) -> dict[str, float | int | None]:
        """``{"p50", "p99", "max", "mean", "min", "count"}`` in milliseconds (None if empty)."""
        if not self.count:
            return {"p50": None, "p99": None, "max": None, "mean": None, "min": None,
                    "count": 0}
        pct = self.percentiles_s((50.0, 99.0))
        return {
            "p50": _ms(pct[50.0]),
            "p99": _ms(pct[99.0]),
            "max": _ms(self.max_s),
            "mean": _ms(self.mean_s),
            "min": _ms(self.min_s),
            "count": self.count,
        }

    def buckets_s(self, bins: int = 16, *, upper_s: float | None = None) -> list[tuple[float, int]]:
        """A coarse histogram for display: ``bins`` equal bins from 0 to ``upper_s``.

        Returns ``(bin upper edge in seconds, count)``; values above ``upper_s``
        (default: the maximum) land in the last bin.
        """
        if not self.count:
            return []
        top_us = (upper_s if upper_s is not None else self.max_s) * _US
        top_us = max(top_us, 1.0)
        edges = [top_us * (i + 1) / bins for i in range(bins)]
        counts = [0] * bins
        for value, count in self._recorded_us():
            index = min(bins - 1, int(value * bins / top_us))
            counts[index] += count
        return [(e / _US, c) for e, c in zip(edges, counts, strict=True)]


def _ms(value_s: float) -> float:
    return round(value_s * 1e3, 6)


@dataclass(frozen=True, slots=True)
class Event:
    """One timing or E2E event of a message."""

    timestamp_s: float
    kind: str
    """``"late"``, ``"missed"``, ``"counter_jump"``, ``"counter_repeat"`` or ``"crc"``."""
    message: str
    detail: str
    count: int = 1
    channel: str = ""
    """The bus channel it happened on (``""`` if the frames name none)."""


class EventLog:
    """The most recent ``maxlen`` events (older ones are dropped, totals are not)."""

    def __init__(self, maxlen: int = 200) -> None:
        self._events: deque[Event] = deque(maxlen=maxlen)

    def add(self, event: Event) -> None:
        """Keep ``event`` (dropping the oldest if full)."""
        self._events.append(event)

    def __iter__(self) -> Iterator[Event]:
        return iter(self._events)

    def __len__(self) -> int:
        return len(self._events)


@dataclass(frozen=True, slots=True)
class ChannelEvents:
    """The events of one bus channel, into the log all channels share: every event
    names its channel, from the first."""

    log: EventLog
    channel: str

    def add(self, t: float, kind: str, message: str, detail: str, count: int = 1) -> None:
        """Keep the event ``kind`` of ``message`` at bus time ``t``."""
        self.log.add(Event(t, kind, message, detail, count, channel=self.channel))


class DecimatedSeries:
    """A time series of at most ``max_points`` points covering the whole run.

    Every ``stride``-th group of samples is reduced to its largest value (a
    timing monitor must not average a spike away); when the buffer fills, pairs
    of points are merged the same way and the stride doubles.
    """

    def __init__(self, max_points: int = 4000) -> None:
        if max_points < 2:
            raise ValueError("max_points must be >= 2")
        self.max_points = max_points
        self.stride = 1
        self._t: list[float] = []
        self._v: list[float] = []
        self._pending: tuple[float, float] | None = None
        self._pending_n = 0

    def add(self, t_s: float, value: float) -> None:
        """Add one sample at time ``t_s``."""
        if self._pending is None or value > self._pending[1]:
            self._pending = (t_s, value)
        self._pending_n += 1
        if self._pending_n >= self.stride:
            self._t.append(self._pending[0])
            self._v.append(self._pending[1])
            self._pending = None
            self._pending_n = 0
            if len(self._t) >= self.max_points:
                self._halve()

    def _halve(self) -> None:
        t, v = self._t, self._v
        nt: list[float] = []
        nv: list[float] = []
        for i in range(0, len(t) - 1, 2):
            j = i if v[i] >= v[i + 1] else i + 1
            nt.append(t[j])
            nv.append(v[j])
        if len(t) % 2:
            nt.append(t[-1])
            nv.append(v[-1])
        self._t, self._v = nt, nv
        self.stride *= 2

    def points(self) -> tuple[list[float], list[float]]:
        """``(times_s, values)`` including a partly filled last group."""
        t, v = list(self._t), list(self._v)
        if self._pending is not None:
            t.append(self._pending[0])
            v.append(self._pending[1])
        return t, v

    def __len__(self) -> int:
        return len(self._t) + (1 if self._pending is not None else 0)
