"""The frame-timing monitor: per-channel, per-message periods judged against the
rate the sender declares (FeelConfig), the DBC or ``--cycle``; loss from the alive
counters; late, stopped and absent messages; E2E verdicts through the codec's own
checker; frame kinds; loop latency, feel-computer timing and bus load; from a live
bus or a log.

In-process use::

    from loader_rt.monitor import Analyzer
    analyzer = Analyzer()                       # the packaged DBC's contract
    verdict = analyzer.feed(arbitration_id, data, timestamp_s)
    analyzer.finish()                           # end of the observation
    report = analyzer.report()
"""

from loader_rt.monitor.analyzer import (
    GATES,
    Analyzer,
    Frame,
    MessageStats,
    Verdict,
)
from loader_rt.monitor.settings import MonitorSettings

__all__ = ["GATES", "Analyzer", "Frame", "MessageStats", "MonitorSettings", "Verdict"]
