"""Opt-in real-time knobs for the daemon process (Linux).

Each knob is applied only when asked for, and each failure is reported as a
:class:`~loader_rt.errors.LoaderError` naming the knob and what to change
(typically: run under the systemd unit, which grants the capabilities).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass

from loader_rt.errors import LoaderError

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class RtOptions:
    """What to set. ``None``/``False`` leaves the process as it is."""

    fifo_priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False
    timer_slack_ns: int | None = None
    freeze_gc: bool = False


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def apply(options: RtOptions) -> list[str]:
    """Apply ``options``; return one line per knob that was set."""
    done: list[str] = []
    if options.cpus is not None:
        try:
            os.sched_setaffinity(0, set(options.cpus))
        except OSError as err:
            raise LoaderError(f"--cpus {options.cpus}: cannot set CPU affinity: {err.strerror}") from err
        done.append(f"cpu affinity {sorted(options.cpus)}")
    if options.timer_slack_ns is not None:
        if _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(options.timer_slack_ns), 0, 0, 0) != 0:
            raise LoaderError(f"--timer-slack-ns: prctl failed: {os.strerror(ctypes.get_errno())}")
        done.append(f"timer slack {options.timer_slack_ns} ns")
    if options.lock_memory:
        if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            raise LoaderError(
                f"--mlock: mlockall failed ({os.strerror(ctypes.get_errno())}); "
                "raise LimitMEMLOCK or run under the systemd unit"
            )
        done.append("memory locked")
    if options.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(options.fifo_priority))
        except (OSError, ValueError) as err:
            raise LoaderError(
                f"--fifo {options.fifo_priority}: cannot set SCHED_FIFO ({err}); "
                "needs CAP_SYS_NICE or LimitRTPRIO (the systemd unit sets both)"
            ) from err
        done.append(f"SCHED_FIFO priority {options.fifo_priority}")
    if options.freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        done.append("gc frozen after start-up; young collections run between frames")
    return done
