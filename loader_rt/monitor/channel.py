"""One bus channel as the monitor sees it: a listening E2E node plus timing per message.

A frame's path through a channel (:meth:`ChannelBase.feed
<loader_rt.monitor.channel_base.ChannelBase.feed>`), one room per concern:

- its bits into the bus load, and the frames not judged (error, remote, filtered,
  unknown id), as every protocol's channel does (:mod:`~loader_rt.monitor.channel_base`);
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

from typing import Any

from loader_rt.codec import Contract
from loader_rt.messages import FeelConfig, FeelTiming, Message
from loader_rt.monitor.channel_base import LOAD_MIN_FRAMES, ChannelBase
from loader_rt.monitor.channel_report import declared_report
from loader_rt.monitor.contract_check import ContractCheck
from loader_rt.monitor.declarations import FeelDeclarations, initial_expectation
from loader_rt.monitor.latency import FeelTimingStats, LoopLatency
from loader_rt.monitor.message_stats import MessageStats, new_message_stats
from loader_rt.monitor.periods import PeriodTracker
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import EventLog
from loader_rt.monitor.verdicts import Verdict

__all__ = ["LOAD_MIN_FRAMES", "ChannelAnalyzer"]


class ChannelAnalyzer(ChannelBase):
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
        super().__init__(name, settings, events)
        self.contract = contract
        self.messages = {
            info.frame_id: new_message_stats(info, name, settings,
                                             *initial_expectation(info, contract, settings))
            for info in contract.messages()}
        self.check = ContractCheck(contract, settings.e2e, self.events)
        self.declarations = FeelDeclarations(contract, settings, self.messages, self.events)
        self.periods = PeriodTracker(settings, self.events, self.declarations.suspended)
        self._replay = self.periods.replay  # bound once: handed over on every frame
        self.latency = LoopLatency(contract, settings.series_points)
        self.feel_timing = FeelTimingStats(contract)

    # ------------------------------------------------------------------ feeding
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
        super().check_timeouts(now)

    # ------------------------------------------------------------------ results
    @property
    def declared(self) -> FeelConfig | None:
        """The feel computer's declaration in force (None before the first FeelConfig)."""
        return self.declarations.declared

    def expected(self) -> list[MessageStats]:
        """The cyclic DBC messages this channel should carry
        (:meth:`FeelDeclarations.expected <loader_rt.monitor.declarations.FeelDeclarations.expected>`;
        :meth:`absent` names them only for a channel that carried DBC traffic)."""
        return self.declarations.expected(self.seen())

    def carries_traffic(self) -> bool:
        """A DBC message seen, or a FeelConfig declaration in force."""
        return bool(self.seen()) or self.declared is not None

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary of this channel."""
        return {**super().report(),
                "declared": declared_report(self.declared),
                "loop_latency_ms": self.latency.report(),
                "feel_timing": self.feel_timing.report()}
