"""``loader-rt monitor --metrics``: the monitor's verdicts as Prometheus metrics.

The live monitor feeds frames from its main thread; prometheus-client's server thread
(:func:`loader_rt.runtime.metrics.serve_metrics`) calls :meth:`MonitorCollector.collect`
on a scrape. Both hold ``lock`` while they touch the analyzer (a scrape copies the
figures it needs under the lock and builds the families outside it), so a scrape never
sees a half-updated message table.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

from loader_rt.monitor.analyzer import Analyzer
from loader_rt.runtime.exporter import counter, gauge

_VERDICTS = ("late", "lost", "missed_estimated", "e2e", "stopped", "errors", "remote",
             "absent")


class MonitorCollector:
    """Totals and per-message verdicts of a live :class:`Analyzer`."""

    def __init__(self, analyzer: Analyzer, instance: str, lock: threading.Lock) -> None:
        self.analyzer, self.instance, self.lock = analyzer, instance, lock

    def collect(self) -> Iterator[Any]:
        inst = self.instance
        with self.lock:
            totals = dict(self.analyzer.totals())
            frames = self.analyzer.frames
            rows = [(m.channel or "", m.name, m.count, m.lost, m.late, m.e2e_errors,
                     m.stops, m.stopped_since is not None) for m in self.analyzer.seen()]
        yield counter("loader_rt_monitor_frames", "Frames the monitor saw.", ["instance"],
                      [([inst], frames)])
        yield gauge("loader_rt_monitor_verdict", "Verdict totals so far (gate on these).",
                    ["instance", "verdict"],
                    [([inst, v], totals.get(v, 0)) for v in _VERDICTS])
        lab = ["instance", "channel", "message"]
        yield counter("loader_rt_monitor_message_frames", "Frames per DBC message.", lab,
                      [([inst, ch, n], c) for ch, n, c, *_ in rows])
        yield counter("loader_rt_monitor_message_lost", "Frames the alive counter skipped.",
                      lab, [([inst, ch, n], lost) for ch, n, _, lost, *_ in rows])
        yield counter("loader_rt_monitor_message_late", "Late frames per message.", lab,
                      [([inst, ch, n], late) for ch, n, _, _, late, *_ in rows])
        yield counter("loader_rt_monitor_message_e2e_errors", "E2E rejections per message.",
                      lab, [([inst, ch, n], e) for ch, n, _, _, _, e, *_ in rows])
        yield counter("loader_rt_monitor_message_stops", "Times a message stopped.", lab,
                      [([inst, ch, n], s) for ch, n, _, _, _, _, s, _ in rows])
        yield gauge("loader_rt_monitor_message_stopped", "1 while a message is stopped.", lab,
                    [([inst, ch, n], float(now)) for ch, n, *_, now in rows])


__all__ = ["MonitorCollector"]
