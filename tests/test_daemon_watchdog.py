"""The systemd watchdog says "the loop is alive and in control", across processes.

A real daemon (``loader-rt run``) and a real plant (``loader-rt plant``) on a
python-can-remote bus; the daemon's ``NOTIFY_SOCKET`` is a datagram socket of this
test, with ``WATCHDOG_USEC=2000000`` as systemd's ``WatchdogSec=2`` gives it. The
plant hangs for 1 s (SIGSTOP): the axis goes SAFE and recovers, and WATCHDOG=1 keeps
coming (no gap above 1 s); then the daemon itself is stopped for 1.5 s (a stuck loop):
the datagrams stop with it.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import RemoteServer, stop_process


class NotifySocket:
    """A systemd notification socket: every datagram with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data.decode("utf-8", "replace")))

    def times(self, field: str) -> list[float]:
        return [t for t, text in list(self.got) if field in text.split("\n")]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def _wait(what: str, ok, procs, timeout_s: float) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not ok():
        for proc in procs:
            assert proc.poll() is None, f"a process exited early while waiting for {what}"
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)  # polling the socket's record against a deadline


def _gaps(times: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(times)]


@pytest.mark.timeout(120)
def test_watchdog_keeps_coming_through_a_loader_hang_and_stops_with_a_stuck_loop(
        can_remote_server: RemoteServer, tmp_path: Path) -> None:
    notify = NotifySocket(tmp_path / "notify.sock")
    bus = ["-i", "remote", "-c", can_remote_server.url, "--profile", "dms-pitch"]
    plant = subprocess.Popen([sys.executable, "-m", "loader_rt", "plant", *bus,
                              "--input", "sine:10@1.0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC="2000000")
    env.pop("WATCHDOG_PID", None)
    daemon = subprocess.Popen([sys.executable, "-m", "loader_rt", "run", *bus, "--json",
                               "--duration", "12", "--rearm-after", "0.5"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    procs = [plant, daemon]
    try:
        _wait("READY=1", lambda: bool(notify.times("READY=1")), procs, 40.0)
        t_ready = notify.times("READY=1")[0]
        _wait("2 s of watchdog", lambda: time.monotonic() > t_ready + 2.0, procs, 10.0)
        # the loader hangs for 1 s: state lost -> SAFE -> recovery
        plant.send_signal(signal.SIGSTOP)
        t_hang = time.monotonic()
        time.sleep(1.0)  # the hang itself (real time is what is tested)
        plant.send_signal(signal.SIGCONT)
        _wait("the recovery", lambda: time.monotonic() > t_hang + 3.5, procs, 10.0)
        # a stuck loop: the daemon stopped for 1.5 s
        daemon.send_signal(signal.SIGSTOP)
        t_stuck = time.monotonic()
        time.sleep(1.5)  # the stuck loop itself
        daemon.send_signal(signal.SIGCONT)
        out, err = daemon.communicate(timeout=60)
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
            stop_process(proc)
        notify.close()
    assert daemon.returncode == 0, err[-2000:]
    dog = [t for t in notify.times("WATCHDOG=1") if t >= t_ready]
    through_hang = [t for t in dog if t_ready <= t <= t_stuck]
    assert through_hang, "no WATCHDOG=1 at all"
    worst = max(_gaps(through_hang))
    assert worst <= 1.0, f"a {worst:.2f} s gap between WATCHDOG=1 through the loader hang"
    # the hang did happen (the axis went safe and recovered)...
    kinds = [e["kind"] for e in json.loads(out)["events"]]
    assert "state_lost" in kinds and kinds.count("engage_sent") >= 2, kinds
    # ...and a stuck loop sends nothing: the gap spans the daemon's stop
    around = [t for t in dog if t_stuck - 1.0 <= t <= t_stuck + 3.0]
    assert max(_gaps(around)) >= 1.4, "WATCHDOG=1 kept coming while the loop was stuck"
