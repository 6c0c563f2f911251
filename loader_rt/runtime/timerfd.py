"""A periodic Linux timerfd on CLOCK_MONOTONIC, as an asyncio frame ticker.

CPython 3.11's selector rounds every timeout up to a whole millisecond, so
``asyncio.sleep``/``call_at`` wake up to 1 ms late: useless at 1 kHz. A
timerfd registered with ``loop.add_reader`` wakes the loop when the kernel
timer fires (hrtimer precision, subject to timer slack). Its read returns
the number of expirations since the last read: more than one means frames
were missed.

``os.timerfd_create`` is used where it exists (Python 3.13+), ctypes otherwise.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import struct
import sys
import time

from loader_rt.errors import LoaderError
from loader_rt.runtime.clock import Clock, MonotonicClock

CLOCK_MONOTONIC = 1
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _timespec(seconds: float) -> _Timespec:
    sec = int(seconds)
    return _Timespec(sec, round((seconds - sec) * 1e9))


def available() -> bool:
    """True where a timerfd can be created (Linux)."""
    return sys.platform.startswith("linux")


class _Timerfd:
    """Create and arm a timerfd (os module on 3.13+, libc through ctypes before)."""

    def __init__(self) -> None:
        if hasattr(os, "timerfd_create"):
            self.fd = os.timerfd_create(CLOCK_MONOTONIC, flags=TFD_NONBLOCK | TFD_CLOEXEC)
            self._libc = None
            return
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.timerfd_settime.argtypes = [
            ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p
        ]
        fd = libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise LoaderError(f"timerfd_create failed: {os.strerror(err)}")
        self.fd = fd
        self._libc = libc

    def arm(self, first_s: float, interval_s: float) -> None:
        """Fire at absolute monotonic time ``first_s``, then every ``interval_s``."""
        if self._libc is None:
            os.timerfd_settime(  # type: ignore[attr-defined,unused-ignore]
                self.fd, flags=TFD_TIMER_ABSTIME, initial=first_s, interval=interval_s
            )
            return
        spec = _Itimerspec(_timespec(interval_s), _timespec(first_s))
        if self._libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None) < 0:
            err = ctypes.get_errno()
            raise LoaderError(f"timerfd_settime failed: {os.strerror(err)}")

    def read_expirations(self) -> int:
        try:
            return int(struct.unpack("Q", os.read(self.fd, 8))[0])
        except BlockingIOError:
            return 0

    def close(self) -> None:
        os.close(self.fd)


class TimerfdTicker:
    """Frame ticker on a periodic timerfd, with an optional busy-wait tail.

    The timer fires ``spin_s`` before each deadline; the ticker then spins
    on ``time.monotonic()`` until the deadline itself. Do not use a tail under
    SCHED_FIFO: RT throttling then stalls the process for tens of ms.
    """

    def __init__(self, *, spin_s: float = 0.0) -> None:
        if not available():
            raise LoaderError("timerfd needs Linux; use the portable sleep ticker")
        self.clock: Clock = MonotonicClock()
        self._spin_s = spin_s
        self._tfd = _Timerfd()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiter: asyncio.Future[int] | None = None
        self._pending = 0
        self._t0 = 0.0
        self._period = 1.0
        self._k = -1

    def start(self, first_deadline_s: float, period_s: float) -> None:
        self._t0, self._period, self._k = first_deadline_s, period_s, -1
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._tfd.fd, self._on_readable)
        self._tfd.arm(first_deadline_s - self._spin_s, period_s)

    def _on_readable(self) -> None:
        self._pending += self._tfd.read_expirations()
        if self._pending and self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(self._pending)

    async def next_frame(self) -> tuple[int, float]:
        if not self._pending:
            assert self._loop is not None, "start() first"
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        expirations, self._pending = self._pending, 0
        # one expiration per grid point; extra ones are frames that were missed
        self._k += expirations
        deadline = self._t0 + self._k * self._period
        while time.monotonic() < deadline:
            pass
        return self._k, deadline

    def close(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self._tfd.fd)
            self._loop = None
        self._tfd.close()
