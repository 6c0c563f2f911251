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

from loader_rt.errors import ConfigError, LoaderError

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29

#: SCHED_FIFO priorities Linux accepts (sched_get_priority_min/max)
FIFO_PRIORITIES = range(1, 100)
#: Timer slack: 1 ns (the unit's TimerSlackNSec=1) .. 1 s; prctl takes an unsigned long,
#: so a negative value would become 2**64 - 1 ns
TIMER_SLACK_NS = range(1, 1_000_000_001)
#: Busy-wait before each deadline, at most this fraction of the frame period (the rest
#: of the frame is for the work; spinning longer only burns the CPU)
MAX_SPIN_FRACTION = 0.5


@dataclass(frozen=True)
class RtOptions:
    """What to set. ``None``/``False`` leaves the process as it is."""

    fifo_priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False
    timer_slack_ns: int | None = None
    freeze_gc: bool = False


def check(options: RtOptions) -> RtOptions:
    """``options`` if every knob is in range, else ``ConfigError`` naming the flag."""
    fifo = options.fifo_priority
    if fifo is not None and (isinstance(fifo, bool) or not isinstance(fifo, int)
                             or fifo not in FIFO_PRIORITIES):
        raise ConfigError(f"--fifo must be {FIFO_PRIORITIES.start}..{FIFO_PRIORITIES.stop - 1}, "
                          f"got {fifo!r}")
    slack = options.timer_slack_ns
    if slack is not None and (isinstance(slack, bool) or not isinstance(slack, int)
                              or slack not in TIMER_SLACK_NS):
        raise ConfigError(f"--timer-slack-ns must be {TIMER_SLACK_NS.start}.."
                          f"{TIMER_SLACK_NS.stop - 1} ns, got {slack!r}")
    if options.cpus is not None:
        cpus = options.cpus
        if not cpus:
            raise ConfigError("--cpus: name at least one CPU")
        if len(set(cpus)) != len(cpus):
            raise ConfigError(f"--cpus {','.join(map(str, cpus))}: a CPU is named twice")
        usable = _usable_cpus()
        if any(c not in usable for c in cpus):
            raise ConfigError(f"--cpus {','.join(map(str, cpus))}: this process may use CPUs "
                              f"{','.join(map(str, sorted(usable)))}")
    return options


def check_spin(spin_s: float, period_s: float) -> float:
    """``spin_s`` if it is finite, >= 0 and at most :data:`MAX_SPIN_FRACTION` of ``period_s``."""
    limit = MAX_SPIN_FRACTION * period_s
    if not (0.0 <= spin_s <= limit):
        raise ConfigError(
            f"--spin-us must be 0..{limit * 1e6:g} us (half the frame period "
            f"{period_s * 1e3:g} ms), got {spin_s * 1e6:g}"
        )
    return spin_s


def _usable_cpus() -> set[int]:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux: any CPU the machine has
        return set(range(os.cpu_count() or 1))


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def apply(options: RtOptions) -> list[str]:
    """Apply ``options``; return one line per knob that was set."""
    check(options)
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
