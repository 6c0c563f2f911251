"""One bus channel as the monitor sees it: a listening E2E node plus timing per message.

Every data frame on a DBC id goes through :meth:`loader_rt.codec.Codec.receive`
of this channel's own :class:`~loader_rt.codec.Codec` (the per-node E2E channel
state over the shared :class:`~loader_rt.codec.Contract`), so the monitor's E2E
verdict on a frame is the daemon's and the virtual loader's verdict: one checker.

Definitions, per message, with ``c`` the expected period and ``tau`` the late
tolerance (see :mod:`loader_rt.monitor.analyzer` for where ``c`` comes from):

- *lost* (messages with an alive counter: the evidence): the frames the counter
  skipped since the last frame with a valid CRC, less the frames that arrived
  in between but failed their check (those arrived: they are E2E errors, not
  loss). Exact while the gap is shorter than the counter's 15 values; a longer
  silence is a ``stopped`` event, and the counter cannot tell how many of its
  frames were lost (``unresolved_gaps``).
- *missed (estimated)* (messages without a counter): a period ``p`` over
  ``(1 + tau) c`` spans ``round(p / c)`` cycles, of which all but one are
  counted as missed. An estimate, labelled so.
- *late*: a frame that came more than ``tau c`` after its expected time, the
  expected time being one cycle after the previous frame plus one cycle per
  frame the counter says was lost. So a lost frame is lost, not late, and a
  burst after a delay is one late frame, not loss.
- *jitter*: ``|period - (1 + lost) p|``, ``p`` the period the feel computer declares
  for its own messages, else the stream's mean period per frame so far (what the
  loader sends at, which no one declares).
- *stopped*: no frame for more than ``k + tau`` cycles (``stop_cycles`` k,
  default 3; so two frames lost in a row are loss, not a stop): an event
  with the time of the last frame, and a ``resumed`` event if it comes back.
  Not raised for the command frames of an axis the feel computer disengaged
  (Control ``Request = Disengage``) or of the command mode it does not run.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from loader_rt.codec import (
    E2E_FAILURE_KINDS,
    FEEL_SENDER,
    P01_COUNTER_MODULUS,
    REJECT_KINDS,
    Codec,
    Contract,
    MessageInfo,
)
from loader_rt.e2e import P01Status
from loader_rt.messages import (
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    FeelTiming,
    Message,
)
from loader_rt.monitor.busload import wire_bits
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import DecimatedSeries, DurationStats, Event, EventLog

__all__ = ["ChannelAnalyzer", "MessageStats", "Verdict"]


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the monitor made of one frame (returned by :meth:`ChannelAnalyzer.feed`)."""

    kind: str
    """``"ok"`` (usable data), ``"syncing"`` (valid, the P01 receiver is not yet
    in sequence), a :data:`loader_rt.codec.REJECT_KINDS` key, or for frames that
    are not judged: ``"unknown_id"``, ``"remote"``, ``"error_frame"``, ``"filtered"``."""
    status: P01Status | None = None
    message: Message | None = None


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
    ``override`` (``--cycle``), ``pending`` (waiting for FeelConfig) or ``none``."""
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
        return sum(n for k, n in self.rejects.items() if k in _CONTRACT_FAILURES)

    @property
    def missed(self) -> int:
        """Lost (counter) plus estimated missed (no counter) frames."""
        return self.lost + self.missed_estimated

    @property
    def rate_hz(self) -> float:
        """Frames per second between the first and the last frame."""
        span = self.last_s - self.first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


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
        self.codec = Codec(contract=contract, e2e=settings.e2e)
        self.events = events
        self.messages: dict[int, MessageStats] = {}
        overrides = dict(settings.cycle_overrides)
        for info in contract.messages():
            stats = MessageStats(info=info, channel=name)
            stats.late_times_s = deque(maxlen=settings.event_times_per_message)
            stats.stop_spans = deque(maxlen=settings.event_times_per_message)
            if settings.series_points:
                stats.series = DecimatedSeries(settings.series_points)
            if info.name in overrides:
                stats.expected_s, stats.source = overrides[info.name], "override"
            elif contract.follows_declaration(info.frame_id) and settings.use_declared:
                stats.source = "pending"
            elif info.cycle_time_s:
                stats.expected_s, stats.source = info.cycle_time_s, "dbc"
            self.messages[info.frame_id] = stats
        self._state_ids = {m.frame_id: m.axis.label for m in contract.messages()
                           if m.axis is not None and m.name.startswith("LoaderState")}
        self._command_ids = {m.frame_id: m.axis.label for m in contract.messages()
                             if m.axis is not None and m.name.startswith(("ForceCmd",
                                                                         "GradientCmd"))}
        self.frames = 0
        self.data_frames = 0
        self.first_s = math.nan
        self.last_s = math.nan
        self.bits_unstuffed = 0.0
        self.bits_actual = 0.0
        self.bits_worst = 0.0
        self._window_start = math.nan
        self._window_bits = 0.0
        self.peak_load_percent = math.nan
        self.unknown_ids: Counter[tuple[int, bool]] = Counter()
        self.remote_frames: Counter[tuple[int, bool]] = Counter()
        self.error_frames = 0
        self.filtered = 0
        self.declared: FeelConfig | None = None
        self._candidate: FeelConfig | None = None
        """A changed declaration seen once, waiting for a second frame to confirm it."""
        self.declared_at_s: float | None = None
        self._axis_mode: dict[str, CommandMode] = {}
        self._disengaged: set[str] = set()
        self._shutdown_s: float | None = None
        """When the feel computer last announced a clean shutdown (FeelConfig Stopped)."""
        self._pending_state: dict[str, float] = {}
        self.loop_latency: dict[str, DurationStats] = {a: DurationStats(1.0) for a in
                                                        sorted(set(self._state_ids.values()))}
        self.loop_latency_all = DurationStats(1.0)
        self.latency_series: dict[str, DecimatedSeries] = (
            {a: DecimatedSeries(settings.series_points) for a in self.loop_latency}
            if settings.series_points else {})
        self.wake_latency = DurationStats(1.0)
        self.compute = DurationStats(1.0)
        self.feel_frames = 0
        self.feel_latest: FeelTiming | None = None
        self._overruns_mod = contract.counter_modulus(FeelTiming, "overruns") or 64
        self._missed_mod = contract.counter_modulus(FeelTiming, "missed") or 64
        self.feel_overruns = 0
        self.feel_missed = 0

    # ------------------------------------------------------------------ feeding
    def feed(self, arbitration_id: int, data: bytes, t: float, *, extended: bool = False,
             fd: bool = False, brs: bool = False, remote: bool = False, error: bool = False,
             dlc: int | None = None, keep: Callable[[int, bool], bool] | None = None) -> Verdict:
        """Account one frame at bus time ``t``; returns the verdict on it."""
        self.frames += 1
        if self.frames == 1:
            self.first_s = self._window_start = t
        self.last_s = t if self.frames == 1 else max(self.last_s, t)
        if error:
            # an error frame's length depends on when the error struck: not in the bus load
            self.error_frames += 1
            self._event(t, "error_frame", "bus", "CAN error frame")
            return Verdict("error_frame")
        self._account_bits(arbitration_id, data, t, extended, fd, brs, remote, dlc)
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
        self._resolve_pending(t)
        if fd and not getattr(stats.info, "is_fd", False):
            # a classic controller (the DBC's messages are classic CAN) sees a form error:
            # the frame never reaches the E2E receiver, and "wrong length" would mislead;
            # it is timed like any frame on the id (as a rejected one is)
            self._timing(stats, t, 0)
            stats.rejects[FD_ON_CLASSIC] += 1
            self._event(t, FD_ON_CLASSIC, stats.name, _REJECT_TEXT[FD_ON_CLASSIC])
            return Verdict(FD_ON_CLASSIC)
        rec = self.codec.receive(arbitration_id, data, is_extended_id=extended)
        if rec.status is not None:
            stats.statuses[rec.status.value] += 1
        lost = self._loss(stats, data, rec.status, t)
        self._timing(stats, t, lost)
        if rec.kind is not None:
            if rec.status is None and stats.has_counter:
                # a frame the P01 check never saw (wrong length): a receive cycle without
                # new data for this id, as the daemon's frame loop counts it
                self.codec.no_new_data(arbitration_id)
            stats.rejects[rec.kind] += 1
            self._event(t, rec.kind, stats.name,
                                  _REJECT_TEXT.get(rec.kind, rec.kind))
            return Verdict(rec.kind, rec.status)
        msg = rec.message
        self._content(stats, msg, t)
        if not rec.usable:
            stats.syncing += 1
            return Verdict("syncing", rec.status, msg)
        return Verdict("ok", rec.status, msg)

    def _event(self, t: float, kind: str, message: str, detail: str, count: int = 1) -> None:
        """An event of this channel (every event names its channel, from the first)."""
        self.events.add(Event(t, kind, message, detail, count, channel=self.name))

    def _account_bits(self, arbitration_id: int, data: bytes, t: float, extended: bool,
                      fd: bool, brs: bool, remote: bool, dlc: int | None) -> None:
        bits = wire_bits(arbitration_id, data, extended=extended, remote=remote, fd=fd,
                         bitrate_switch=brs, dlc=dlc, nominal_bitrate=self.settings.bitrate,
                         data_bitrate=self.settings.data_bitrate)
        self.bits_unstuffed += bits.unstuffed
        self.bits_actual += bits.actual
        self.bits_worst += bits.worst
        window = self.settings.load_window_s
        while t >= self._window_start + window:
            load = 100.0 * self._window_bits / (self.settings.bitrate * window)
            if not load <= self.peak_load_percent:  # NaN-safe max
                self.peak_load_percent = load
            self._window_start += window
            self._window_bits = 0.0
            if t >= self._window_start + 1000 * window:  # long silence: skip ahead
                self._window_start = t
        self._window_bits += bits.actual

    def _loss(self, stats: MessageStats, data: bytes, status: P01Status | None,
              t: float) -> int:
        """Frames lost before this one, from the alive counter (0 without a counter)."""
        if not stats.has_counter:
            return 0
        if status is None or status is P01Status.WRONGCRC:
            stats.untrusted += 1  # it arrived, but its counter cannot be trusted
            return 0
        counter = data[1] & 0x0F
        last, stats.last_counter = stats.last_counter, counter
        between, stats.untrusted = stats.untrusted, 0
        if last is None:
            return 0
        missing = (counter - last - 1) % P01_COUNTER_MODULUS
        if (counter - last) % P01_COUNTER_MODULUS == 0:
            return 0  # repeated: not new, nothing lost
        cycle = _send_period(stats)
        gap = t - stats.last_s if stats.count else 0.0
        if cycle and gap >= (P01_COUNTER_MODULUS - 0.5) * cycle:
            stats.unresolved_gaps += 1  # the counter wrapped at least once: cannot tell
        lost = max(0, missing - between)
        if lost:
            stats.lost += lost
            stats.lost_events += 1
            self._event(t, "lost", stats.name,
                                  f"alive counter {last} -> {counter}: {lost} frame(s) lost",
                                  lost)
        return lost

    def _timing(self, stats: MessageStats, t: float, lost: int) -> None:
        stats.count += 1
        if stats.count == 1:
            stats.first_s = stats.last_s = t
            return
        period = t - stats.last_s
        if period < 0:
            stats.out_of_order += 1
            return
        previous = stats.last_s
        stats.last_s = t
        stats.period.record(period)
        if stats.series is not None:
            stats.series.add(t, period)
        if stats.source == "pending":
            stats.pending.append((t, period, lost))
            return
        self._judge(stats, t, period, lost, previous)

    def _judge(self, stats: MessageStats, t: float, period: float, lost: int,
               previous: float) -> None:
        cycle = stats.expected_s
        if not cycle:
            return
        # lost frames are counted at the sender's period (LoaderState: the loader's
        # 1 ms), lateness at the expected one (LoaderState: its consumer's period)
        send = _send_period(stats) or cycle
        slots = lost + 1
        stats.jitter.record(abs(period - slots * _jitter_reference(stats, period, slots, send)))
        tau = self.settings.late_tolerance
        if stats.stopped_since is not None:
            self._resume(stats, t)
        elif period > (self.settings.stop_cycles + tau) * cycle and \
                not self._suspended(stats, previous):
            self._stop(stats, previous)
            self._resume(stats, t)
        if period - lost * send > (1.0 + tau) * cycle:
            stats.late += 1
            stats.late_times_s.append(t)
            self._event(t, "late", stats.name,
                                  f"period {period * 1e3:.3f} ms (expected "
                                  f"{(lost * send + cycle) * 1e3:g} ms, {stats.source})")
            if not stats.has_counter:
                slots_seen = round(period / cycle)
                if slots_seen >= 2:
                    stats.missed_estimated += slots_seen - 1
                    self._event(t, "missed_estimated", stats.name,
                                          f"~{slots_seen - 1} frame(s) missing (estimated "
                                          "from the gap: no alive counter)", slots_seen - 1)

    def _stop(self, stats: MessageStats, since: float) -> None:
        stats.stops += 1
        stats.stopped_since = since
        stats.stop_spans.append((since, None))
        self._event(since, "stopped", stats.name,
                              f"no frame for {self.settings.stop_cycles:g} cycles of "
                              f"{(stats.expected_s or 0) * 1e3:g} ms")

    def _resume(self, stats: MessageStats, t: float) -> None:
        since = stats.stopped_since
        stats.stopped_since = None
        if stats.stop_spans and stats.stop_spans[-1][1] is None:
            stats.stop_spans[-1] = (stats.stop_spans[-1][0], t)
        silent = t - since if since is not None else 0.0
        detail = f"after {silent * 1e3:.3f} ms"
        send = _send_period(stats)
        if stats.has_counter and send and silent >= (P01_COUNTER_MODULUS - 0.5) * send:
            detail += " (longer than the counter's 15 frames: loss cannot be counted)"
        self._event(t, "resumed", stats.name, detail)

    def _suspended(self, stats: MessageStats, since: float) -> bool:
        """True if the sender ended this stream on purpose: the feel computer announced
        its clean shutdown after the silence began at ``since`` (every one of its
        messages), or disengaged the axis, or streams the other mode."""
        info = stats.info
        if info.sender != FEEL_SENDER:
            return False
        if self._shutdown_s is not None and self._shutdown_s >= since:
            return True
        if info.axis is None:
            return False
        axis = info.axis.label
        if axis in self._disengaged:
            return True
        mode = self._axis_mode.get(axis) or (self.declared.mode if self.declared else None)
        return info.streamed_in is not None and mode is not None and info.streamed_in is not mode

    def _content(self, stats: MessageStats, msg: Message | None, t: float) -> None:
        fid = stats.frame_id
        if isinstance(msg, FeelConfig):
            # the rate is the sender's word: never from a frame that failed E2E or a
            # second sender's (same counter, other content: neither reaches here), and a
            # change of it only once two frames in a row say it (a forged frame with a
            # guessed counter cannot change the periods every verdict is judged by)
            self._consider(msg, t)
            if msg.stopped:  # the shutdown announcement: the silence after it is meant
                self._shutdown_s = t
                self._event(t, "shutdown", stats.name,
                            "the feel computer announced a clean shutdown")
        elif isinstance(msg, ControlCommand):
            axis = msg.axis.label
            self._axis_mode[axis] = msg.mode
            if msg.request is ControlRequest.DISENGAGE:
                self._disengaged.add(axis)
            elif msg.request is ControlRequest.ENGAGE:
                self._disengaged.discard(axis)
        elif isinstance(msg, FeelTiming):
            self._feel_timing(msg)
        if fid in self._state_ids:
            self._pending_state[self._state_ids[fid]] = t
        elif fid in self._command_ids:
            axis = self._command_ids[fid]
            self._disengaged.discard(axis)
            sent = self._pending_state.pop(axis, None)
            if sent is not None:
                latency = t - sent
                self.loop_latency[axis].record(latency)
                self.loop_latency_all.record(latency)
                if axis in self.latency_series:
                    self.latency_series[axis].add(t, latency)

    def _consider(self, cfg: FeelConfig, t: float) -> None:
        old = self.declared
        if old is None or _same_rates(cfg, old) or (
                self._candidate is not None and _same_rates(cfg, self._candidate)):
            self._candidate = None
            self._declare(cfg, t)
            return
        self._candidate = cfg
        self._event(t, "declaration", "FeelConfig",
                    f"frame period {cfg.frame_period_s * 1e3:g} ms declared (was "
                    f"{old.frame_period_s * 1e3:g} ms): taken once confirmed")

    def _declare(self, cfg: FeelConfig, t: float) -> None:
        old = self.declared
        if old is None or (cfg.frame_period_s, cfg.state_period_s) != \
                (old.frame_period_s, old.state_period_s):
            for stats in self.messages.values():
                fid = stats.frame_id
                if stats.source in ("pending", "declared", "dbc") and \
                        self.contract.follows_declaration(fid) and self.settings.use_declared:
                    stats.expected_s = self.contract.expected_period_s(fid, cfg)
                    if stats.source == "pending":
                        stats.source = "declared"
                        self._replay(stats)
                    stats.source = "declared"
        self.declared = cfg
        self.declared_at_s = t

    def _resolve_pending(self, t: float) -> None:
        """Without a FeelConfig within the grace time, fall back to the DBC cycle times."""
        if self.declared is None and t - self.first_s >= self.settings.declaration_grace_s:
            self.fall_back()

    def fall_back(self) -> None:
        """Judge every message still waiting for a declaration against its DBC cycle."""
        for stats in self.messages.values():
            if stats.source == "pending":
                stats.expected_s, stats.source = stats.info.cycle_time_s, "dbc"
                self._replay(stats)

    def _replay(self, stats: MessageStats) -> None:
        pending = list(stats.pending)
        stats.pending.clear()
        for t, period, lost in pending:
            self._judge(stats, t, period, lost, t - period)

    def _feel_timing(self, timing: FeelTiming) -> None:
        self.feel_frames += 1
        previous = self.feel_latest
        if previous is not None:
            # cumulative counts sent modulo 2^length (DBC CounterWraps): unwrap
            self.feel_overruns += (timing.overruns - previous.overruns) % self._overruns_mod
            self.feel_missed += (timing.missed - previous.missed) % self._missed_mod
        self.feel_latest = timing
        self.wake_latency.record(timing.wake_latency_us * 1e-6)
        self.compute.record(timing.compute_us * 1e-6)

    # ------------------------------------------------------------------ timeouts
    def check_timeouts(self, now: float) -> None:
        """Raise ``stopped`` for every message silent for ``stop_cycles`` cycles at ``now``
        (the end of a log, or the present on a live bus)."""
        self._resolve_pending(now)
        k, tau = self.settings.stop_cycles, self.settings.late_tolerance
        for stats in self.messages.values():
            cycle = stats.expected_s
            if not stats.count or stats.stopped_since is not None or not cycle:
                continue
            if now - stats.last_s > (k + tau) * cycle and not self._suspended(stats, stats.last_s):
                self._stop(stats, stats.last_s)

    # ------------------------------------------------------------------ results
    def seen(self) -> list[MessageStats]:
        """Statistics of the DBC messages that appeared, in frame-id order."""
        return [s for _, s in sorted(self.messages.items()) if s.count]

    def expected(self) -> list[MessageStats]:
        """The cyclic DBC messages this channel should carry.

        With a FeelConfig: the messages of the declared axes and of the command
        mode streamed (StreamedInMode), plus the axis-less ones. Without: the
        axes and modes seen in any frame (every mode if no mode-specific frame
        was seen); every cyclic message if no DBC message was seen at all (but
        :meth:`absent` names them only for a channel that carried DBC traffic).
        """
        seen = self.seen()
        cyclic = [s for _, s in sorted(self.messages.items()) if s.info.cycle_time_s]
        if not seen and self.declared is None:
            return cyclic
        if self.declared is not None:
            axes = {a.label for a in self.declared.axes}
            modes = {self.declared.mode, *self._axis_mode.values()}
        else:
            axes = {s.info.axis.label for s in seen if s.info.axis is not None}
            modes = {s.info.streamed_in for s in seen if s.info.streamed_in is not None}
            modes |= set(self._axis_mode.values())
            if not modes:
                modes = set(CommandMode)
        return [s for s in cyclic
                if (s.info.axis is None or s.info.axis.label in axes)
                and (s.info.streamed_in is None or s.info.streamed_in in modes)]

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
        duration = self.duration_s
        if duration <= 0:
            return 0.0
        bits = self.bits_unstuffed if unstuffed else self.bits_worst if worst else self.bits_actual
        return 100.0 * bits / (self.settings.bitrate * duration)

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
        messages: dict[str, Any] = {}
        for s in self.seen():
            period = s.period.summary_ms()
            jitter = s.jitter.summary_ms()
            messages[s.name] = {
                "frame_id": s.frame_id,
                "count": s.count,
                "rate_hz": round(s.rate_hz, 6),
                "cycle_ms": _ms(s.info.cycle_time_s),
                "expected_ms": _ms(s.expected_s),
                "expected_from": s.source,
                "verdict": ("periods only: no declared rate and no DBC cycle time"
                            if not s.expected_s else "judged"),
                "period_ms": {k: period[k] for k in ("p50", "p99", "max", "mean", "min")},
                "jitter_ms": {k: jitter[k] for k in ("p50", "p99", "max")},
                "late": s.late,
                "missed": s.missed,
                "lost": s.lost if s.has_counter else None,
                "lost_events": s.lost_events,
                "missed_estimated": None if s.has_counter else s.missed_estimated,
                "loss_from": "alive counter" if s.has_counter else "estimated from gaps",
                "unresolved_gaps": s.unresolved_gaps,
                "stopped": s.stops,
                "stopped_now": s.stopped_since is not None,
                "stops": [{"stopped_s": round(a, 6),
                           "resumed_s": None if b is None else round(b, 6)}
                          for a, b in s.stop_spans],
                "e2e_errors": s.e2e_errors,
                "rejected": {k: s.rejects[k] for k in _REPORTED_REJECTS if s.rejects[k]},
                "e2e_status": dict(sorted(s.statuses.items())),
                "syncing": s.syncing,
                "out_of_order": s.out_of_order,
                "late_times_s": [round(t, 6) for t in s.late_times_s],
            }
        latency: dict[str, Any] = dict(self.loop_latency_all.summary_ms())
        for axis, stats in self.loop_latency.items():
            if stats.count:
                latency[axis] = stats.summary_ms()
        feel: dict[str, Any] = {"frames": self.feel_frames}
        if self.feel_latest is not None:
            latest = self.feel_latest
            feel.update({
                "wake_latency_ms": self.wake_latency.summary_ms(),
                "compute_ms": self.compute.summary_ms(),
                "frame_counter": latest.frame_counter,
                "overruns": latest.overruns,
                "missed": latest.missed,
                "overruns_during_monitor": self.feel_overruns,
                "missed_during_monitor": self.feel_missed,
            })
        declared = None
        if self.declared is not None:
            declared = {"frame_period_ms": round(self.declared.frame_period_s * 1e3, 6),
                        "mode": self.declared.mode.name.lower(),
                        "axes": [a.label for a in self.declared.axes],
                        "state_period_ms": round(self.declared.state_period_s * 1e3, 6)}
        return {
            "duration_s": round(self.duration_s, 6),
            "frames": self.frames,
            "data_frames": self.data_frames,
            "remote_frames": {_id_key(i, e): n for (i, e), n in sorted(self.remote_frames.items())},
            "error_frames": self.error_frames,
            "filtered_out": self.filtered,
            "bus_load_percent": round(self.bus_load_percent(), 4),
            "bus_load_percent_worst": round(self.bus_load_percent(worst=True), 4),
            "bus_load_percent_unstuffed": round(self.bus_load_percent(unstuffed=True), 4),
            "bus_load_percent_peak": (None if math.isnan(self.peak_load_percent)
                                      else round(self.peak_load_percent, 4)),
            "bus_load_low_sample": self.load_low_sample,
            "declared": declared,
            "messages": messages,
            "absent": self.absent(),
            "unknown_ids": {_id_key(i, e): n for (i, e), n in sorted(self.unknown_ids.items())},
            "loop_latency_ms": latency,
            "feel_timing": feel,
            "totals": self.totals(),
        }


LOAD_MIN_FRAMES = 100
"""Fewer frames than this make a bus load figure a low-sample one (flagged)."""

FD_ON_CLASSIC = "fd_on_classic"
"""Verdict on a CAN FD frame carrying a DBC id whose message is classic CAN."""
_CONTRACT_FAILURES = E2E_FAILURE_KINDS | {FD_ON_CLASSIC}
_REPORTED_REJECTS = (*REJECT_KINDS, FD_ON_CLASSIC)

_REJECT_TEXT = {
    FD_ON_CLASSIC: "a CAN FD frame on a classic CAN message of the DBC",
    "length": "wrong data length for the DBC message",
    "crc": "E2E CRC does not match",
    "counter": "alive counter 15 is invalid",
    "range": "a raw value outside its signal's range",
    "repeated": "alive counter repeated, same content (not new data)",
    "sequence": "alive counter outside the accepted window (P01 WRONGSEQUENCE)",
    "conflict": "alive counter repeated with other content (two senders?)",
}


def _jitter_reference(stats: MessageStats, period: float, slots: int, send: float) -> float:
    """The period a frame's jitter is measured from: the declared one for the feel
    computer's messages (it says when it sends), else the stream's own mean period per
    frame so far (the loader sends ``LoaderState`` at a rate nobody declares: its DBC
    cycle is the fastest allowed, not the one used, so a regular 256 Hz stream measured
    against 1 ms showed 2.9 ms of "jitter")."""
    if stats.info.sender == FEEL_SENDER and stats.source in ("declared", "override"):
        return send
    stats.slot_sum_s += period / slots
    stats.slot_count += 1
    return stats.slot_sum_s / stats.slot_count


def _send_period(stats: MessageStats) -> float | None:
    """How often the sender sends the message (what its 15-value counter wraps over):
    the declared rate for the feel computer's messages, else the DBC cycle time
    (LoaderState's expected period is its consumer's, the loader sends faster)."""
    if stats.info.sender == FEEL_SENDER:
        return stats.expected_s if stats.source != "pending" else None
    return stats.info.cycle_time_s


def _ms(value_s: float | None) -> float | None:
    return None if not value_s else round(value_s * 1e3, 6)


def _id_key(arb_id: int, extended: bool) -> str:
    """``0x123`` for a standard id, ``0x18FF00FEx`` for an extended one (never merged)."""
    return f"0x{arb_id:08X}x" if extended else f"0x{arb_id:03X}"


def _same_rates(a: FeelConfig, b: FeelConfig) -> bool:
    return (a.frame_period_s, a.state_period_s, a.mode, a.pitch, a.roll, a.yaw) == (
        b.frame_period_s, b.state_period_s, b.mode, b.pitch, b.roll, b.yaw)
