"""Period, jitter, loss, late and stopped verdicts per message (:class:`PeriodTracker`).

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
  for its own messages (or the profile sets, for an ODrive host's setpoints), else the stream's mean period per frame so far (what the
  loader sends at, which no one declares).
- *stopped*: no frame for more than ``k + tau`` cycles (``stop_cycles`` k,
  default 3; so two frames lost in a row are loss, not a stop): an event
  with the time of the last frame, and a ``resumed`` event if it comes back.
  Not raised for a stream its sender ended on purpose (the ``suspended``
  predicate, :meth:`loader_rt.monitor.declarations.FeelDeclarations.suspended`).

A message waiting for its declared rate (source ``pending``) keeps its periods;
:meth:`PeriodTracker.replay` judges them once the rate is known.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from loader_rt.codec import FEEL_SENDER, P01_COUNTER_MODULUS
from loader_rt.e2e import P01Status
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import ChannelEvents

__all__ = ["PeriodTracker", "ended_on_purpose"]


def ended_on_purpose(said_s: float | None, since_s: float, stats: MessageStats,
                     settings: MonitorSettings) -> bool:
    """The sender said at ``said_s`` that it ends this stream (a shutdown announcement, a
    disengage, IDLE, a stop): that explains a silence begun at ``since_s`` (the stream's
    last frame) if it came as the stream ended, from one period before its last frame
    to the stop window after it. A stream that fell silent longer before had stopped
    already: a later goodbye does not excuse it."""
    if said_s is None:
        return False
    cycle = stats.expected_s or 0.0
    return since_s - cycle - 1e-9 <= said_s <= \
        since_s + (settings.stop_cycles + settings.late_tolerance) * cycle + 1e-9

Suspended = Callable[[MessageStats, float], bool]
"""``(stats, since_s) -> True`` if the sender ended the stream on purpose at ``since_s``."""


class PeriodTracker:
    """The timing verdicts of one channel's messages.

    Parameters
    ----------
    settings
        Late tolerance and stop cycles.
    events
        Where this channel's events go.
    suspended
        Whether a silence from a given time was meant (no ``stopped`` then).
    """

    def __init__(self, settings: MonitorSettings, events: ChannelEvents,
                 suspended: Suspended) -> None:
        self.settings = settings
        self.events = events
        self.suspended = suspended

    def loss(self, stats: MessageStats, data: bytes, status: P01Status | None,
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
            self.events.add(t, "lost", stats.name,
                            f"alive counter {last} -> {counter}: {lost} frame(s) lost", lost)
        return lost

    def timing(self, stats: MessageStats, t: float, lost: int) -> None:
        """Account the frame at ``t`` (``lost`` frames before it): its period, judged now
        or, while the message waits for its declared rate, once it is known."""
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

    def replay(self, stats: MessageStats) -> None:
        """Judge the periods kept while ``stats`` waited for its expected period."""
        pending = list(stats.pending)
        stats.pending.clear()
        for t, period, lost in pending:
            self._judge(stats, t, period, lost, t - period)

    def check_timeouts(self, messages: Iterable[MessageStats], now: float) -> None:
        """Raise ``stopped`` for every message silent for ``stop_cycles`` cycles at ``now``."""
        k, tau = self.settings.stop_cycles, self.settings.late_tolerance
        for stats in messages:
            cycle = stats.expected_s
            if not stats.count or stats.stopped_since is not None or not cycle:
                continue
            if now - stats.last_s > (k + tau) * cycle and not self.suspended(stats, stats.last_s):
                self._stop(stats, stats.last_s)

    # ------------------------------------------------------------------ verdicts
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
        self._stop_or_resume(stats, t, period, previous, cycle)
        if period - lost * send > (1.0 + self.settings.late_tolerance) * cycle:
            self._late(stats, t, period, lost * send, cycle)

    def _stop_or_resume(self, stats: MessageStats, t: float, period: float, previous: float,
                        cycle: float) -> None:
        """A frame after a silence: ``resumed`` (and ``stopped`` first if no check
        raised it during the silence)."""
        if stats.stopped_since is not None:
            self._resume(stats, t)
        elif period > (self.settings.stop_cycles + self.settings.late_tolerance) * cycle and \
                not self.suspended(stats, previous):
            self._stop(stats, previous)
            self._resume(stats, t)

    def _late(self, stats: MessageStats, t: float, period: float, lost_s: float,
              cycle: float) -> None:
        """A late frame (``lost_s``: the time of the frames the counter says were lost);
        without a counter, the cycles the gap spans are estimated missed."""
        stats.late += 1
        stats.late_times_s.append(t)
        self.events.add(t, "late", stats.name,
                        f"period {period * 1e3:.3f} ms (expected "
                        f"{(lost_s + cycle) * 1e3:g} ms, {stats.source})")
        if not stats.has_counter:
            slots_seen = round(period / cycle)
            if slots_seen >= 2:
                stats.missed_estimated += slots_seen - 1
                self.events.add(t, "missed_estimated", stats.name,
                                f"~{slots_seen - 1} frame(s) missing (estimated "
                                "from the gap: no alive counter)", slots_seen - 1)

    def _stop(self, stats: MessageStats, since: float) -> None:
        stats.stops += 1
        stats.stopped_since = since
        stats.stop_spans.append((since, None))
        self.events.add(since, "stopped", stats.name,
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
        self.events.add(t, "resumed", stats.name, detail)


def _jitter_reference(stats: MessageStats, period: float, slots: int, send: float) -> float:
    """The period a frame's jitter is measured from: the declared one for the feel
    computer's messages (it says when it sends), else the stream's own mean period per
    frame so far (the loader sends ``LoaderState`` at a rate nobody declares: its DBC
    cycle is the fastest allowed, not the one used, so a regular 256 Hz stream measured
    against 1 ms showed 2.9 ms of "jitter")."""
    if stats.info.sender == FEEL_SENDER and stats.source in ("declared", "override", "profile"):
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
