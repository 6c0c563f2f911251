"""The signal handover of ``loader_rt.runtime.signals`` in-process: a storm of signals
from another thread is handled on the loop, in order (the nesting a storm caused in a
real process is held by tests/test_daemon_signals.py's storms); the one CPython race report
for an ignored stop signal is dropped, every other unraisable exception is not."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import threading
from types import SimpleNamespace
from typing import Any

import pytest

from loader_rt.runtime import signals


def test_a_storm_from_another_thread_runs_the_callbacks_on_the_loop() -> None:
    seen: list[int] = []
    stop = threading.Event()

    def storm() -> None:
        while not stop.is_set():
            os.kill(os.getpid(), signal.SIGUSR2)

    async def main() -> None:
        loop_thread = threading.current_thread()
        replaced = signals.take_over({signal.SIGUSR2: lambda: seen.append(
            1 if threading.current_thread() is loop_thread else 0)})
        sender = threading.Thread(target=storm)
        sender.start()
        try:
            for _ in range(200):  # the loop keeps turning under the storm
                await asyncio.sleep(0.001)
        finally:
            stop.set()
            sender.join()
            await asyncio.sleep(0.01)
            signals.hand_over(replaced)

    previous = signal.getsignal(signal.SIGUSR2)
    asyncio.run(main())
    assert signal.getsignal(signal.SIGUSR2) == previous  # handed back
    assert len(seen) >= 1 and set(seen) == {1}  # on the loop's thread, each one


def test_callbacks_run_in_arrival_order_and_one_that_raises_keeps_the_rest() -> None:
    order: list[str] = []

    def boom() -> None:
        order.append("USR1")
        raise RuntimeError("callback failed")

    async def main() -> None:
        aio = asyncio.get_running_loop()
        errors: list[BaseException] = []
        aio.set_exception_handler(lambda _loop, ctx: errors.append(ctx["exception"]))
        replaced = signals.take_over({signal.SIGUSR1: boom,
                                      signal.SIGUSR2: lambda: order.append("USR2")})
        try:
            signal.raise_signal(signal.SIGUSR1)
            signal.raise_signal(signal.SIGUSR2)
            for _ in range(5):
                await asyncio.sleep(0)
        finally:
            signals.hand_over(replaced)
        assert [str(e) for e in errors] == ["callback failed"]

    asyncio.run(main())
    assert order == ["USR1", "USR2"]


def _unraisable(err: BaseException) -> Any:
    return SimpleNamespace(exc_type=type(err), exc_value=err, exc_traceback=None,
                           err_msg=None, object=None)


def test_the_ignored_race_report_is_dropped_for_ignored_signals_only(
        monkeypatch: pytest.MonkeyPatch) -> None:
    reported: list[str] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: reported.append(str(u.exc_value)))
    monkeypatch.setattr(signals, "_IGNORED", set())
    previous = signal.getsignal(signal.SIGUSR2)
    try:
        signals.ignore([signal.SIGUSR2])
        assert signal.getsignal(signal.SIGUSR2) == signal.SIG_IGN
        hook = sys.unraisablehook
        hook(_unraisable(OSError(f"Signal {int(signal.SIGUSR2)} ignored due to race "
                                 "condition")))
        hook(_unraisable(OSError(f"Signal {int(signal.SIGUSR1)} ignored due to race "
                                 "condition")))
        hook(_unraisable(ValueError("something else")))
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert reported == [f"Signal {int(signal.SIGUSR1)} ignored due to race condition",
                        "something else"]
