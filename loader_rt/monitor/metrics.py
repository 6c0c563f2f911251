"""``loader-rt monitor --metrics``: the monitor's verdicts as Prometheus metrics.

The live monitor feeds frames from its main thread; prometheus-client's server thread
(:func:`loader_rt.runtime.metrics.serve_metrics`) calls :meth:`MonitorCollector.collect`
on a scrape, at most once every ``--metrics-cache-ms``. Both hold ``lock`` while they touch the analyzer (a scrape copies the
figures it needs under the lock and builds the families outside it), so a scrape never
sees a half-updated message table.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

from loader_rt.monitor.analyzer import Analyzer
from loader_rt.runtime.exporter import LABEL, counter, gauge

COUNTED_VERDICTS = ("late", "lost", "missed_estimated", "e2e", "stopped", "errors", "remote")
"""Verdicts that only grow during a run: ``loader_rt_monitor_verdicts_total{verdict}``
(each from zero; ``increase()`` over a window is what happened in it)."""


class MonitorCollector:
    """Totals and per-message verdicts of a live :class:`Analyzer` (``name``: the
    ``loader`` label; name the monitor after the bus it watches, i.e. its daemon's
    name, and its series join the daemon's)."""

    def __init__(self, analyzer: Analyzer, name: str, lock: threading.Lock) -> None:
        self.analyzer, self.name, self.lock = analyzer, name, lock

    def collect(self) -> Iterator[Any]:
        name = self.name
        with self.lock:
            totals = dict(self.analyzer.totals())
            frames = self.analyzer.frames
            rows = [(m.channel or "", m.name, m.count, m.lost, m.late, m.e2e_errors,
                     m.stops, m.stopped_since is not None) for m in self.analyzer.seen()]
        yield counter("loader_rt_monitor_frames", "Frames the monitor saw.", [LABEL],
                      [([name], frames)])
        yield counter("loader_rt_monitor_verdicts", "Verdicts so far, by kind (the --fail-on "
                      "conditions that count events).", [LABEL, "verdict"],
                      [([name, v], totals.get(v, 0)) for v in COUNTED_VERDICTS])
        yield gauge("loader_rt_monitor_absent_messages", "Expected messages not seen (so "
                    "far: falls when one appears).", [LABEL], [([name], totals.get("absent", 0))])
        lab = [LABEL, "channel", "message"]
        yield counter("loader_rt_monitor_message_frames", "Frames per DBC message.", lab,
                      [([name, ch, n], c) for ch, n, c, *_ in rows])
        yield counter("loader_rt_monitor_message_lost", "Frames the alive counter skipped.",
                      lab, [([name, ch, n], lost) for ch, n, _, lost, *_ in rows])
        yield counter("loader_rt_monitor_message_late", "Late frames per message.", lab,
                      [([name, ch, n], late) for ch, n, _, _, late, *_ in rows])
        yield counter("loader_rt_monitor_message_e2e_errors", "E2E rejections per message.",
                      lab, [([name, ch, n], e) for ch, n, _, _, _, e, *_ in rows])
        yield counter("loader_rt_monitor_message_stops", "Times a message stopped.", lab,
                      [([name, ch, n], st) for ch, n, _, _, _, _, st, _ in rows])
        yield gauge("loader_rt_monitor_message_stopped", "1 while a message is stopped.", lab,
                    [([name, ch, n], float(now)) for ch, n, *_, now in rows])


__all__ = ["COUNTED_VERDICTS", "MonitorCollector"]
