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
