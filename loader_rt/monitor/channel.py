"""One bus channel as the monitor sees it: a listening E2E node plus timing per message.

A frame's path through a channel (:meth:`ChannelAnalyzer.feed`), one room per concern:

- its bits into the bus load (:mod:`~loader_rt.monitor.load_meter`);
- frames not judged (error, remote, filtered, unknown id) counted here;
- the E2E and contract verdict, the codec's own (:mod:`~loader_rt.monitor.contract_check`,
  with the vocabulary in :mod:`~loader_rt.monitor.verdicts`);
- loss, period, jitter, late and stopped (:mod:`~loader_rt.monitor.periods`, where
  they are defined) into the message's record (:mod:`~loader_rt.monitor.message_stats`);
- what a usable frame says: the feel computer's declared rates, modes and engagement
  (:mod:`~loader_rt.monitor.declarations`, which also sets each message's expected
  period), loop latency and the feel computer's own timing (:mod:`~loader_rt.monitor.latency`).

The report's pieces are in :mod:`~loader_rt.monitor.channel_report`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from loader_rt.codec import Contract
from loader_rt.messages import FeelConfig, FeelTiming, Message
from loader_rt.monitor.channel_report import declared_report, id_counts, message_report
from loader_rt.monitor.contract_check import ContractCheck
from loader_rt.monitor.declarations import FeelDeclarations, initial_expectation
from loader_rt.monitor.latency import FeelTimingStats, LoopLatency
from loader_rt.monitor.load_meter import BusLoadMeter
from loader_rt.monitor.message_stats import MessageStats, new_message_stats
from loader_rt.monitor.periods import PeriodTracker
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import ChannelEvents, EventLog
from loader_rt.monitor.verdicts import Verdict

__all__ = ["LOAD_MIN_FRAMES", "ChannelAnalyzer"]

LOAD_MIN_FRAMES = 100
"""Fewer frames than this make a bus load figure a low-sample one (flagged)."""


class ChannelAnalyzer:
    """Timing, E2E, loss, timeouts, loop latency and bus load of one channel.

    Parameters
    ----------
    name
        Channel name as the frames carry it (``""`` if they carry none).
    contract
        The DBC contract (shared by all channels).
    settings
        A :class:`loader_rt.monitor.settings.MonitorSettings`.
    events
        Where events go (shared by all channels).
    """

    def __init__(self, name: str, contract: Contract, settings: MonitorSettings,
                 events: EventLog) -> None:
        self.name = name
        self.contract = contract
        self.settings = settings
        self.events = ChannelEvents(events, name)
        self.messages: dict[int, MessageStats] = {
            info.frame_id: new_message_stats(info, name, settings,
                                             *initial_expectation(info, contract, settings))
            for info in contract.messages()}
        self.check = ContractCheck(contract, settings.e2e, self.events)
        self.declarations = FeelDeclarations(contract, settings, self.messages, self.events)
        self.periods = PeriodTracker(settings, self.events, self.declarations.suspended)
        self._replay = self.periods.replay  # bound once: handed over on every frame
        self.load = BusLoadMeter(settings)
        self.latency = LoopLatency(contract, settings.series_points)
        self.feel_timing = FeelTimingStats(contract)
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
        stats = None if extended else self.messages.get(arbitration_id)
        if stats is None:
            self.unknown_ids[(arbitration_id, extended)] += 1
            return Verdict("unknown_id")
        return self._judge(stats, arbitration_id, data, t, fd)

    def _clock(self, t: float) -> None:
        """The channel's first and latest frame times."""
        self.frames += 1
        if self.frames == 1:
            self.first_s = t
            self.load.start(t)
        self.last_s = t if self.frames == 1 else max(self.last_s, t)

    def _judge(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float,
               fd: bool) -> Verdict:
        """A data frame of a DBC message: contract verdict, timing, then its content."""
        self.declarations.resolve_pending(t, self.first_s, self._replay)
        if self.check.fd_on_classic(stats, fd):
            # it never reaches the E2E receiver, but it is timed like any frame on the id
            # (as a rejected one is)
            self.periods.timing(stats, t, 0)
            return self.check.reject_fd(stats, t)
        rec = self.check.receive(stats, arbitration_id, data, extended=False)
        lost = self.periods.loss(stats, data, rec.status, t)
        self.periods.timing(stats, t, lost)
        if rec.kind is not None:
            return self.check.reject(stats, arbitration_id, rec.kind, rec.status, t)
        self._content(stats, rec.message, t)
        if not rec.usable:
            stats.syncing += 1
            return Verdict("syncing", rec.status, rec.message)
        return Verdict("ok", rec.status, rec.message)

    def _content(self, stats: MessageStats, msg: Message | None, t: float) -> None:
        """What a valid frame says (the sender's word, its timing, loop latency)."""
        if isinstance(msg, FeelTiming):
            self.feel_timing.add(msg)
        else:
            self.declarations.observe(stats, msg, t, self._replay)
        axis = self.latency.observe(stats.frame_id, t)
        if axis is not None:
            self.declarations.commanded(axis)

    def fall_back(self) -> None:
        """Judge every message still waiting for a declaration against its DBC cycle."""
        self.declarations.fall_back(self._replay)

    def check_timeouts(self, now: float) -> None:
        """Raise ``stopped`` for every message silent for ``stop_cycles`` cycles at ``now``
        (the end of a log, or the present on a live bus)."""
        self.declarations.resolve_pending(now, self.first_s, self._replay)
        self.periods.check_timeouts(self.messages.values(), now)

    # ------------------------------------------------------------------ results
    @property
    def declared(self) -> FeelConfig | None:
        """The feel computer's declaration in force (None before the first FeelConfig)."""
        return self.declarations.declared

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
        """Statistics of the DBC messages that appeared, in frame-id order."""
        return [s for _, s in sorted(self.messages.items()) if s.count]

    def expected(self) -> list[MessageStats]:
        """The cyclic DBC messages this channel should carry
        (:meth:`FeelDeclarations.expected <loader_rt.monitor.declarations.FeelDeclarations.expected>`;
        :meth:`absent` names them only for a channel that carried DBC traffic)."""
        return self.declarations.expected(self.seen())

    def absent(self) -> list[str]:
        """Expected messages (see :meth:`expected`) that never appeared although the
        observation lasted more than one of their periods (plus the tolerance)."""
        if not self.seen() and self.declared is None:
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
        """The JSON-shaped summary of this channel."""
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
            "declared": declared_report(self.declared),
            "messages": {s.name: message_report(s) for s in self.seen()},
            "absent": self.absent(),
            "unknown_ids": id_counts(self.unknown_ids),
            "loop_latency_ms": self.latency.report(),
            "feel_timing": self.feel_timing.report(),
            "totals": self.totals(),
        }
