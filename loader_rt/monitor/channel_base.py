"""What every channel view shares, whatever protocol it judges (:class:`ChannelBase`).

A frame's path through a channel (:meth:`ChannelBase.feed`): its bits into the bus load
(:mod:`~loader_rt.monitor.load_meter`); frames not judged (error, remote, filtered,
unknown id) counted here; a data frame of a known message handed to the protocol's
hook (``_judge``), which times it with :class:`~loader_rt.monitor.periods.PeriodTracker`
and reads its content. The protocols:

- the project DBC (:class:`loader_rt.monitor.channel.ChannelAnalyzer`: E2E, the feel
  computer's declarations, loop latency);
- ODrive CANSimple (:class:`loader_rt.monitor.cansimple.CanSimpleChannel`: no E2E, the
  periods the profile's ``[odrive]`` section sets, the drives' heartbeats);
- CiA 402 over CANopen (:class:`loader_rt.monitor.canopen_view.CanOpenChannel`);
- moteus on CAN FD (:class:`loader_rt.monitor.moteus_view.MoteusChannel`, 29-bit ids).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from loader_rt.monitor.channel_report import id_counts, message_report
from loader_rt.monitor.latency import LoopLatency
from loader_rt.monitor.load_meter import BusLoadMeter
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.periods import PeriodTracker
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import ChannelEvents, EventLog
from loader_rt.monitor.verdicts import Verdict

__all__ = ["LOAD_MIN_FRAMES", "ChannelBase"]

LOAD_MIN_FRAMES = 100
"""Fewer frames than this make a bus load figure a low-sample one (flagged)."""


class ChannelBase:
    """Counters, bus load, period verdicts and the common report of one channel.

    A subclass sets :attr:`messages` and :attr:`periods` in its ``__init__`` and
    implements ``_judge`` (a data frame of one of its messages) and :meth:`expected`
    (:meth:`carries_traffic` as it needs).
    """

    messages: dict[int, MessageStats]
    periods: PeriodTracker
    extended_ids = False
    """The protocol's ids are 29-bit (moteus) rather than 11-bit: the other kind is unknown."""
    latency: LoopLatency
    """Loader state -> command latency per axis (empty where the protocol has none)."""

    def __init__(self, name: str, settings: MonitorSettings, events: EventLog) -> None:
        self.name = name
        self.settings = settings
        self.events = ChannelEvents(events, name)
        self.load = BusLoadMeter(settings)
        self.frames = 0
        self.data_frames = 0
        self.first_s = math.nan
        self.last_s = math.nan
        self.unknown_ids: Counter[tuple[int, bool]] = Counter()
        self.remote_frames: Counter[tuple[int, bool]] = Counter()
        self.error_frames = 0
        self.filtered = 0

    # ------------------------------------------------------------------ feeding
    def feed(self, arbitration_id: int, data: bytes, t: float, *, extended: bool = False,
             fd: bool = False, brs: bool = False, remote: bool = False, error: bool = False,
             dlc: int | None = None, keep: Callable[[int, bool], bool] | None = None) -> Verdict:
        """Account one frame at bus time ``t``; returns the verdict on it."""
        self._clock(t)
        if error:
            # an error frame's length depends on when the error struck: not in the bus load
            self.error_frames += 1
            self.events.add(t, "error_frame", "bus", "CAN error frame")
            return Verdict("error_frame")
        self.load.add(arbitration_id, data, t, extended=extended, fd=fd, brs=brs,
                      remote=remote, dlc=dlc)
        if keep is not None and not keep(arbitration_id, extended):
            self.filtered += 1
            return Verdict("filtered")
        if remote:
            self.remote_frames[(arbitration_id, extended)] += 1
            return Verdict("remote")
        self.data_frames += 1
        stats = self.messages.get(arbitration_id) if extended == self.extended_ids else None
        if stats is None:
            self.unknown_ids[(arbitration_id, extended)] += 1
            return Verdict("unknown_id")
        return self._judge(stats, arbitration_id, data, t, fd)

    def _judge(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float,
               fd: bool) -> Verdict:
        raise NotImplementedError

    def _clock(self, t: float) -> None:
        """The channel's first and latest frame times."""
        self.frames += 1
        if self.frames == 1:
            self.first_s = t
            self.load.start(t)
        self.last_s = t if self.frames == 1 else max(self.last_s, t)

    def fall_back(self) -> None:
        """The end of the observation: judge what waits for a rate (nothing by default)."""

    def check_timeouts(self, now: float) -> None:
        """Raise ``stopped`` for every message silent for ``stop_cycles`` cycles at ``now``
        (the end of a log, or the present on a live bus)."""
        self.periods.check_timeouts(self.messages.values(), now)

    # ------------------------------------------------------------------ results
    def expected(self) -> list[MessageStats]:
        """The cyclic messages this channel should carry."""
        raise NotImplementedError

    def carries_traffic(self) -> bool:
        """Whether this channel is a loader bus at all (else nothing is absent on it)."""
        return bool(self.seen())

    @property
    def bits_unstuffed(self) -> float:
        """Bits seen without stuff bits."""
        return self.load.bits_unstuffed

    @property
    def bits_actual(self) -> float:
        """Bits seen with each frame's real stuff bits."""
        return self.load.bits_actual

    @property
    def bits_worst(self) -> float:
        """Bits seen with the worst-case stuff bits."""
        return self.load.bits_worst

    def seen(self) -> list[MessageStats]:
        """Statistics of the messages that appeared, in frame-id order."""
        return [s for _, s in sorted(self.messages.items()) if s.count]

    def absent(self) -> list[str]:
        """Expected messages (see :meth:`expected`) that never appeared although the
        observation lasted more than one of their periods (plus the tolerance)."""
        if not self.carries_traffic():
            return []  # not a loader bus (see Analyzer.absent for a run without any)
        span = self.duration_s
        tau = self.settings.late_tolerance
        return [s.name for s in self.expected() if not s.count
                and span > (1 + tau) * (s.expected_s or s.info.cycle_time_s or 0.0)]

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame of this channel."""
        return self.last_s - self.first_s if self.frames > 1 else 0.0

    @property
    def load_low_sample(self) -> bool:
        """True if the bus load rests on too little traffic to mean much: fewer than
        :data:`LOAD_MIN_FRAMES` frames or less than one load window (``load_window_s``)."""
        return self.frames < LOAD_MIN_FRAMES or self.duration_s < self.settings.load_window_s

    def bus_load_percent(self, *, worst: bool = False, unstuffed: bool = False) -> float:
        """Mean bus load of this channel, percent of the nominal bit rate."""
        return self.load.mean_percent(self.duration_s, worst=worst, unstuffed=unstuffed)

    def totals(self) -> dict[str, int]:
        """Verdict totals of this channel (the ``--fail-on`` conditions)."""
        seen = self.seen()
        return {
            "late": sum(s.late for s in seen),
            "lost": sum(s.lost for s in seen),
            "missed_estimated": sum(s.missed_estimated for s in seen),
            "missed": sum(s.missed for s in seen),
            "e2e": sum(s.e2e_errors for s in seen),
            "stopped": sum(s.stops for s in seen),
            "absent": len(self.absent()),
            "errors": self.error_frames,
            "remote": sum(self.remote_frames.values()),
        }

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary of this channel (a protocol adds its own keys)."""
        peak = self.load.peak_percent
        return {
            "duration_s": round(self.duration_s, 6),
            "frames": self.frames,
            "data_frames": self.data_frames,
            "remote_frames": id_counts(self.remote_frames),
            "error_frames": self.error_frames,
            "filtered_out": self.filtered,
            "bus_load_percent": round(self.bus_load_percent(), 4),
            "bus_load_percent_worst": round(self.bus_load_percent(worst=True), 4),
            "bus_load_percent_unstuffed": round(self.bus_load_percent(unstuffed=True), 4),
            "bus_load_percent_peak": None if math.isnan(peak) else round(peak, 4),
            "bus_load_low_sample": self.load_low_sample,
            "messages": {s.name: message_report(s) for s in self.seen()},
            "absent": self.absent(),
            "unknown_ids": id_counts(self.unknown_ids),
            "totals": self.totals(),
        }
