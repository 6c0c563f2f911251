"""Signal handlers for an asyncio frame loop that never fall back to the default action.

``loop.add_signal_handler`` is the obvious tool, but removing one (and closing the
loop, which removes them all) resets the signal to ``SIG_DFL``: a SIGTERM in the
instant between that and whatever the program installs next kills the process
(rc -15) after its summary was printed, which a signal storm hits every time. Here
each handler is a plain ``signal.signal`` handler that hands the work to the event
loop (``call_soon_threadsafe``: the loop wakes at once), and :func:`hand_over`
replaces it by the next disposition in one ``signal.signal`` call: there is no
instant without a handler.
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable, Mapping
from typing import Any

Handlers = dict[signal.Signals, Any]
"""The dispositions a :func:`take_over` replaced, by signal (for :func:`hand_over`)."""


def take_over(callbacks: Mapping[signal.Signals, Callable[[], None]]) -> Handlers:
    """Run ``callbacks[sig]()`` on the running event loop when ``sig`` arrives.

    Returns the dispositions replaced. Outside the main thread nothing is installed
    (an empty result): the caller's thread owner handles the signals.
    """
    aio = asyncio.get_running_loop()
    replaced: Handlers = {}
    for sig, callback in callbacks.items():
        def on_signal(_signum: int, _frame: object,
                      callback: Callable[[], None] = callback) -> None:
            if not aio.is_closed():  # a signal the closed loop cannot take changes nothing
                aio.call_soon_threadsafe(callback)

        try:
            replaced[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread
            break
    return replaced


def hand_over(replaced: Handlers, after: Any = None) -> None:
    """Swap the handlers of :func:`take_over` for ``after`` (e.g. ``signal.SIG_IGN``),
    or, if None, for the dispositions they replaced: one call per signal."""
    for sig, previous in replaced.items():
        signal.signal(sig, previous if after is None else after)


__all__ = ["Handlers", "hand_over", "take_over"]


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
