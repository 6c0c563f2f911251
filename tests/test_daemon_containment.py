"""The daemon never dies mid-loop (issue 9): failed sends, a lost transport and a log
that cannot be written each end with the stated outcome, no traceback, the record intact.

Faults are injected: a real python-can bus whose send raises (a BusABC subclass over the
virtual bus), a python-can-remote server stopped mid-run, a log writer on a full disk.
"""

from __future__ import annotations

import asyncio
import dataclasses
import errno
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import pytest

from loader_rt.bus import read_log
from loader_rt.config import load_profile
from loader_rt.feel.supervision import EventKind
from loader_rt.messages import Axis
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.events import LoopEventKind
from loader_rt.testing.faults import Fault, run_in_process

DMS = load_profile("dms-pitch")


class FullQueueBus:
    """The feel computer's bus with a transmit queue that fills up (ENOBUFS on socketcan)
    from ``fail_from_s`` of the loop's clock on."""

    def __init__(self, bus: can.BusABC, clock: Any, fail_from_s: float) -> None:
        self.bus, self.clock, self.fail_from_s = bus, clock, fail_from_s
        self.channel_info = "full-queue test bus"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.clock.now() >= self.fail_from_s:
            raise can.CanOperationError("Transmit buffer full", error_code=errno.ENOBUFS)
        self.bus.send(msg, timeout=timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout=timeout)


def test_persistent_send_failures_go_safe_and_are_counted() -> None:
    def setup(run):  # type: ignore[no-untyped-def]
        link = run.loop.link  # the project's DBC link: a transmit queue that fills up
        link.bus = FullQueueBus(link.bus, run.loop.clock, 2.0)

    fault = Fault("full queue", "", lambda run, t: None, lambda run: ("", True), setup=setup,
                  duration_s=3.0, cross_process=False)
    # a loader watchdog slower than the feel computer's own count, so the count acts first
    slow = DMS.replace(loader=dataclasses.replace(DMS.loader, watchdog_timeout_s=0.5))
    run = run_in_process(fault, slow)
    loop = run.loop
    assert loop is not None
    assert loop.tx_failures > 0 and loop.tx_fail_frames > 0
    kinds = loop.events.kinds()
    assert kinds.count(LoopEventKind.SEND_FAILED) == 1  # one event per run of failures
    assert EventKind.SEND_FAILURES in kinds
    t_safe = run.first_fault_s(2.0)
    limit = DMS.loader.e2e_failure_limit
    assert t_safe is not None and t_safe <= 2.0 + (limit + 1) * DMS.period_s
    # the loader, no longer commanded, latches its own safe state (its watchdog)
    assert any(s.latched for s in run.samples if s.t_s > 2.6)


class BrokenWriter:
    """A log writer on a disk that fills up after ``after`` frames."""

    def __init__(self, after: int) -> None:
        self.after, self.n, self.stopped = after, 0, False

    def write(self, *args: Any, **kwargs: Any) -> None:
        from loader_rt.errors import LogWriteError

        self.n += 1
        if self.n > self.after:
            raise LogWriteError("log 'x.blf': write failed: No space left on device")

    on_message_received = write

    def stop(self) -> None:
        self.stopped = True


@pytest.mark.parametrize("policy", ["continue", "stop"])
def test_a_log_that_cannot_be_written_is_an_event_not_a_crash(policy: str) -> None:
    options = RunOptions(sim=True, simulated_clock=True, duration_s=3.0, pilot="step:20",
                         log_path=Path("x.blf"), log_failure=policy)
    said: list[str] = []
    daemon = Daemon(DMS, options, say=said.append)
    writer = BrokenWriter(after=200)

    import loader_rt.runtime.runlog as daemon_mod  # the run log opens its writer here

    real = daemon_mod.open_log_writer
    daemon_mod.open_log_writer = lambda path, force=False: writer  # type: ignore[assignment]
    try:
        summary = asyncio.run(daemon.run())
    finally:
        daemon_mod.open_log_writer = real  # type: ignore[assignment]
    assert summary["log"]["failed"] and summary["log"]["frames"] == 200
    assert any("logging disabled" in s for s in said)
    assert any(e["kind"] == "log_failed" for e in summary["events"])
    assert writer.stopped  # closed at the end all the same
    assert summary["axes"]["pitch"]["phase"] == "stopped"
    if policy == "continue":
        assert summary["outcome"] == "completed"
        assert summary["axes"]["pitch"]["overshoot"] is not None  # controlled to the end
    else:
        assert summary["outcome"] == "log_failed"


@pytest.mark.timeout(60)
def test_transport_lost_mid_run_ends_with_summary_closed_log_exit_3(
        can_remote_server: Any, tmp_path: Path) -> None:
    url = can_remote_server.url
    log = tmp_path / "run.blf"
    plant = subprocess.Popen([sys.executable, "-m", "loader_rt", "plant", "-i", "remote", "-c",
                              url, "--duration", "60"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    daemon = subprocess.Popen([sys.executable, "-m", "loader_rt", "run", "-i", "remote", "-c",
                               url, "--json", "--log", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not (log.exists() and log.stat().st_size > 20_000):  # it is running, logging
            assert daemon.poll() is None, daemon.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.05)
        can_remote_server.stop()
        out, err = daemon.communicate(timeout=30)
    finally:
        for p in (daemon, plant):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert daemon.returncode == 3, err
    assert "Traceback" not in err
    assert len([line for line in err.splitlines() if "error" in line]) == 1
    summary = json.loads(out)
    assert summary["outcome"] == "bus_lost"
    assert any(e["kind"] == "bus_lost" for e in summary["events"])
    # the log was closed properly: python-can reads it to the end
    frames = list(read_log(log))
    assert len(frames) > 100
    assert summary["log"]["frames"] >= len(frames) - 1
    assert Axis.PITCH.label in summary["axes"]
