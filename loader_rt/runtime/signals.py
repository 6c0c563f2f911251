"""Signal handlers for an asyncio frame loop that never fall back to the default action.

``loop.add_signal_handler`` is the obvious tool, but removing one (and closing the
loop, which removes them all) resets the signal to ``SIG_DFL``: a SIGTERM in the
instant between that and whatever the program installs next kills the process
(rc -15) after its summary was printed, which a signal storm hits every time. Here
each handler is a plain ``signal.signal`` handler that hands the work to the event
loop (``call_soon_threadsafe``: the loop wakes at once), and :func:`hand_over`
replaces it by the next disposition in one ``signal.signal`` call: there is no
instant without a handler.

A switch to ``SIG_IGN`` goes through :func:`ignore`. A signal that lands (in any
thread: blocking it in the main thread does not stop the kernel handing it to
another) while a Python handler is installed but runs only after the switch is found
tripped with no Python handler left; CPython then writes ``OSError: Signal 15 ignored
due to race condition`` and a traceback to stderr as an unraisable exception (a signal
storm after the summary hit it). The signal was meant to be ignored and was, so that
one report is dropped; every other unraisable exception is reported as before.
"""

from __future__ import annotations

import asyncio
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

Handlers = dict[signal.Signals, Any]
"""The dispositions a :func:`take_over` replaced, by signal (for :func:`hand_over`)."""


def take_over(callbacks: Mapping[signal.Signals, Callable[[], None]]) -> Handlers:
    """Run ``callbacks[sig]()`` on the running event loop when ``sig`` arrives, once per
    signal, in the order they arrived.

    A Python signal handler runs between two bytecodes, also inside another handler:
    one that schedules its callback itself (``call_soon_threadsafe``: dozens of frames
    and a write) nests once per signal of a storm, up to a RecursionError. So the
    handler only queues the signal; the first one of a batch schedules one drain.

    Returns the dispositions replaced. Outside the main thread nothing is installed
    (an empty result): the caller's thread owner handles the signals.
    """
    aio = asyncio.get_running_loop()
    arrived: deque[int] = deque()

    def drain() -> None:
        try:
            while arrived:
                callbacks[signal.Signals(arrived.popleft())]()
        finally:  # a callback that raised leaves the rest for the next turn
            if arrived and not aio.is_closed():
                aio.call_soon(drain)

    def on_signal(signum: int, _frame: object) -> None:
        scheduled = bool(arrived)
        arrived.append(signum)
        if not scheduled and not aio.is_closed():  # a closed loop: changes nothing
            aio.call_soon_threadsafe(drain)

    replaced: Handlers = {}
    for sig in callbacks:
        try:
            replaced[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread
            break
    return replaced


def ignore(signals: Iterable[signal.Signals]) -> None:
    """Set ``signals`` to ``SIG_IGN`` for good (see the module's note on the race it
    leaves CPython to report, and :func:`_drop_ignored_race`). Main thread only
    (``signal.signal`` raises ValueError elsewhere)."""
    signals = tuple(signals)
    _IGNORED.update(signals)
    if sys.unraisablehook is not _drop_ignored_race:
        global _UNRAISABLE
        _UNRAISABLE = sys.unraisablehook
        sys.unraisablehook = _drop_ignored_race
    for sig in signals:
        signal.signal(sig, signal.SIG_IGN)


_IGNORED: set[int] = set()
"""The signals :func:`ignore` set to ``SIG_IGN``."""
_UNRAISABLE = sys.unraisablehook
"""The hook :func:`_drop_ignored_race` hands everything else to."""


def _drop_ignored_race(unraisable: Any) -> None:
    """``sys.unraisablehook`` that drops CPython's report of an ignored signal's race
    for the signals :func:`ignore` set to ``SIG_IGN`` (the signal was meant to be
    ignored, and it was); anything else goes to the hook it replaced."""
    err = unraisable.exc_value
    if isinstance(err, OSError) and any(
            str(err) == f"Signal {sig} ignored due to race condition" for sig in _IGNORED):
        return
    _UNRAISABLE(unraisable)


def hand_over(replaced: Handlers, after: Any = None) -> None:
    """Swap the handlers of :func:`take_over` for ``after`` (e.g. ``signal.SIG_IGN``),
    or, if None, for the dispositions they replaced: one call per signal (a handler
    for a handler, no instant without one; to ``SIG_IGN`` through :func:`ignore`)."""
    if after is signal.SIG_IGN:
        ignore(replaced)
        return
    for sig, previous in replaced.items():
        signal.signal(sig, previous if after is None else after)


__all__ = ["Handlers", "hand_over", "ignore", "take_over"]


class StopSignals:
    """What the run's stop signals said: the first one stops, a second while fading
    changes nothing (the fade-out is what keeps the pilot safe), one after the run
    ended is ignored, each said once on stderr."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say = say
        self.name: str | None = None
        """The signal that stopped the run (None: none did)."""
        self.at_start_up = False
        """It arrived before the loop existed: the run ends before anything engages."""
        self._late = False

    def stop(self, sig: int, *, ended: bool, running: bool, fade_out_s: float) -> bool:
        """Record ``sig``; True if it starts the stop (``running``: the loop fades out)."""
        name = signal.Signals(sig).name
        if ended:  # said once: a storm of them must not flood stderr
            if not self._late:
                self._late = True
                self.say(f"{name} after the run ended: ignored")
            return False
        if self.name is not None:
            self.say(f"{name}: already stopping")
            return False
        self.name = name
        if not running:
            self.at_start_up = True
            self.say(f"{name} during start-up: stopping before anything engages")
        else:
            self.say(f"{name}: fading out over {fade_out_s:g} s")
        return True
