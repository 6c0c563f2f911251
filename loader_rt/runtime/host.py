"""The host's duties after every frame: READY once, the systemd watchdog, STATUS=
lines and the simulator link's events on stderr (``loader_rt.runtime.notify``).

WATCHDOG=1 says "the loop is alive and in control of its safety": frames on time
and every axis in a phase the loop controls (RUNNING, a recovery, the safe law, a
stop's fade), not "every axis is healthy" (a loader hang must not get the daemon
killed in the middle of its recovery). Sent from the frame itself: a stuck loop
sends none.
"""

from __future__ import annotations

from collections.abc import Callable

from loader_rt.flight.link import LinkEventKind
from loader_rt.runtime.events import EventLog, LoopEvent, LoopEventKind
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.notify import Notifier
from loader_rt.runtime.timing import FrameStats

_QUIET = (LinkEventKind.LINK_BACK, LinkEventKind.LINK_RESTARTED)


def status_line(loop: FeelLoop, stats: FrameStats) -> str:
    """The STATUS= line: mode, period, frame counters, wake p99, every axis's phase."""
    return (
        f"{loop.mode.name.lower()} T={loop.period_s * 1e3:g}ms frames={stats.frames} "
        f"overruns={stats.overruns} missed={stats.missed} "
        f"wake p99={stats.wake_latency.percentile_us(99):.0f}us "
        f"axes={','.join(f'{k}:{v}' for k, v in loop.phases().items())}"
    )


class HostDuties:
    """READY, WATCHDOG=1, STATUS= and the link's events, for one loop."""

    def __init__(self, loop: FeelLoop, stats: FrameStats, notifier: Notifier,
                 events: EventLog, *, say: Callable[[str], None], say_link: bool) -> None:
        self.loop, self.stats, self.notifier, self.events = loop, stats, notifier, events
        self.say, self.say_link = say, say_link
        period = loop.period_s
        self._status_every = max(1, round(1.0 / period))
        self._watchdog_every = max(1, round(0.25 / period))
        self.ready_sent = False
        """READY=1 went out: every axis ran with the loader confirming it, once."""
        self._events_said = 0

    def after_frame(self, deadline_s: float) -> None:
        loop, stats = self.loop, self.stats
        if not self.ready_sent and loop.confirmed:  # every axis RUNNING, confirmed
            self.ready_sent = True
            self.notifier.ready(status_line(loop, stats))
            self.events.add(LoopEvent(deadline_s, LoopEventKind.READY))
        n = loop.frames
        if (n % self._watchdog_every == 0 and loop.in_control
                and stats.last_wake_latency_s < loop.period_s):
            self.notifier.watchdog()
        if n % self._status_every == 0:
            self.notifier.status(status_line(loop, stats))
            if self.say_link:
                self._say_link_events()

    def _say_link_events(self) -> None:
        """The simulator link's events since the last call, as warnings on stderr
        (lost, faded, implausible, version) or notes (back, restarted); once a second."""
        events = self.events
        total = len(events) + events.dropped
        new = min(total - self._events_said, len(events))
        self._events_said = total
        if new <= 0:
            return
        for e in list(events)[-new:]:
            if isinstance(e.kind, LinkEventKind):
                self.say(("" if e.kind in _QUIET else "warning: ") + e.text)


__all__ = ["HostDuties", "status_line"]
