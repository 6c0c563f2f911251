"""Bounded statistics: HDR percentiles against numpy, decimation keeps spikes, bounded events."""

from __future__ import annotations

import random

import numpy as np
import pytest

from loader_rt.monitor.stats import DecimatedSeries, DurationStats, Event, EventLog


def test_percentiles_match_numpy_within_hdr_resolution() -> None:
    rng = random.Random(3)
    values = [rng.lognormvariate(-7, 0.5) for _ in range(20_000)]  # ~1 ms, long tail
    stats = DurationStats()
    for v in values:
        stats.record(v)
    pct = stats.percentiles_s((50.0, 99.0, 100.0))
    for p in (50.0, 99.0):
        exact = float(np.percentile(values, p, method="inverted_cdf"))
        assert pct[p] == pytest.approx(exact, rel=2e-3, abs=1e-6)  # 3 digits + 1 us rounding
    assert pct[100.0] == stats.max_s == max(values)
    assert stats.mean_s == pytest.approx(sum(values) / len(values))


def test_out_of_range_values_are_counted_not_lost() -> None:
    stats = DurationStats(highest_s=0.01)
    for v in (0.001, 0.5, -0.001):
        stats.record(v)
    assert (stats.count, stats.clamped, stats.negative) == (2, 1, 1)
    assert stats.max_s == 0.5  # the exact maximum survives the clamp
    assert DurationStats().summary_ms()["p99"] is None


def test_decimated_series_is_bounded_and_keeps_the_spike() -> None:
    series = DecimatedSeries(max_points=100)
    for i in range(100_000):
        series.add(i * 1e-3, 5.0 if i == 73_123 else 1.0)
    t, v = series.points()
    assert len(t) <= 100
    assert max(v) == 5.0 and t[v.index(5.0)] == pytest.approx(73.123)
    assert t[0] < 1.0 and t[-1] > 99.0  # still covers the whole run


def test_event_log_keeps_the_most_recent() -> None:
    log = EventLog(maxlen=3)
    for k in range(10):
        log.add(Event(float(k), "late", "X", ""))
    assert [e.timestamp_s for e in log] == [7.0, 8.0, 9.0]
