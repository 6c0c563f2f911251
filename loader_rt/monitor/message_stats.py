"""Everything the monitor tracks for one DBC message on one channel (:class:`MessageStats`).

The rooms of a channel fill it: :mod:`~loader_rt.monitor.periods` the periods,
jitter, loss, late and stopped figures, :mod:`~loader_rt.monitor.contract_check` the
E2E statuses and rejections, :mod:`~loader_rt.monitor.declarations` the expected
period and where it comes from; :mod:`~loader_rt.monitor.channel_report` reads it.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

from loader_rt.codec import MessageInfo
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import DecimatedSeries, DurationStats
from loader_rt.monitor.verdicts import CONTRACT_FAILURES

__all__ = ["MessageStats", "new_message_stats"]


@dataclass
class MessageStats:
    """Everything tracked for one DBC message on one channel."""

    info: MessageInfo
    channel: str
    count: int = 0
    first_s: float = math.nan
    last_s: float = math.nan
    period: DurationStats = field(default_factory=DurationStats)
    jitter: DurationStats = field(default_factory=DurationStats)
    expected_s: float | None = None
    source: str = "none"
    """Where the expected period comes from: ``declared`` (FeelConfig), ``dbc``,
    ``override`` (``--cycle``), ``pending`` (waiting for FeelConfig), ``profile`` (an
    ODrive profile's rates, :mod:`loader_rt.monitor.cansimple`) or ``none``."""
    late: int = 0
    lost: int = 0
    lost_events: int = 0
    missed_estimated: int = 0
    unresolved_gaps: int = 0
    stops: int = 0
    stopped_since: float | None = None
    stop_spans: deque[tuple[float, float | None]] = field(default_factory=lambda: deque(maxlen=20))
    out_of_order: int = 0
    rejects: Counter[str] = field(default_factory=Counter)
    statuses: Counter[str] = field(default_factory=Counter)
    syncing: int = 0
    last_counter: int | None = None
    untrusted: int = 0
    """Frames that arrived since the last valid-CRC frame but failed their check."""
    late_times_s: deque[float] = field(default_factory=lambda: deque(maxlen=20))
    pending: deque[tuple[float, float, int]] = field(default_factory=lambda: deque(maxlen=4096))
    series: DecimatedSeries | None = None
    slot_sum_s: float = 0.0
    slot_count: int = 0
    """Sum and count of the periods per frame (period / (1 + lost)): the mean period
    a stream's jitter is measured from when its sender declares none."""

    @property
    def name(self) -> str:
        """DBC message name."""
        return self.info.name

    @property
    def frame_id(self) -> int:
        """Arbitration id."""
        return self.info.frame_id

    @property
    def has_counter(self) -> bool:
        """True if the frames carry an E2E alive counter (loss is measured, not estimated)."""
        return self.info.has_e2e

    @property
    def e2e_errors(self) -> int:
        """Frames rejected by the E2E/contract checks (:data:`E2E_FAILURE_KINDS`, and CAN
        FD frames on the DBC's classic messages)."""
        return sum(n for k, n in self.rejects.items() if k in CONTRACT_FAILURES)

    @property
    def missed(self) -> int:
        """Lost (counter) plus estimated missed (no counter) frames."""
        return self.lost + self.missed_estimated

    @property
    def rate_hz(self) -> float:
        """Frames per second between the first and the last frame."""
        span = self.last_s - self.first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def new_message_stats(info: MessageInfo, channel: str, settings: MonitorSettings,
                      expected_s: float | None, source: str) -> MessageStats:
    """The empty record of ``info`` on ``channel``, bounded as ``settings`` say, judged
    against ``expected_s`` (from ``source``, see :attr:`MessageStats.source`)."""
    stats = MessageStats(info=info, channel=channel)
    stats.late_times_s = deque(maxlen=settings.event_times_per_message)
    stats.stop_spans = deque(maxlen=settings.event_times_per_message)
    if settings.series_points:
        stats.series = DecimatedSeries(settings.series_points)
    stats.expected_s, stats.source = expected_s, source
    return stats
