"""The frame-timing monitor: per-message periods, late/missed frames, E2E health,
loop latency, feel-computer timing and bus load, from a live bus or a log.

In-process use (e.g. from the daemon)::

    from loader_rt.monitor import Analyzer
    analyzer = Analyzer(codec)
    analyzer.feed(arbitration_id, data, timestamp_s)
    report = analyzer.report()
"""

from loader_rt.monitor.analyzer import GATES, Analyzer, Frame, MessageStats, MonitorSettings

__all__ = ["GATES", "Analyzer", "Frame", "MessageStats", "MonitorSettings"]
