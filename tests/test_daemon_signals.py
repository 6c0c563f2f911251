"""Signals to the daemon process at start-up, mid-run and in the shutdown window (issue 9),
and storms of them after the summary (issue 22): each ends with its stated outcome and
exit code, says what happened, and no traceback.

Real processes (``python -m loader_rt run --sim --clock real``), real signals; waits
are polls with deadlines on what the process prints.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from typing import Any

import pytest

RUN = [sys.executable, "-m", "loader_rt", "run", "--sim", "--clock", "real", "--json",
       "--input", "none"]


_NOTIFY: dict[int, socket.socket] = {}
"""Each spawned daemon's NOTIFY_SOCKET (its READY=1 says it runs engaged), by pid."""


def _spawn(*extra: str) -> subprocess.Popen[str]:
    path = os.path.join(tempfile.mkdtemp(prefix="signals-notify-"), "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    env = dict(os.environ, PYTHONUNBUFFERED="1", NOTIFY_SOCKET=path)
    proc = subprocess.Popen([*RUN, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    _NOTIFY[proc.pid] = sock
    return proc


def _caught(pid: int, sig: signal.Signals, field: str = "SigCgt") -> bool:
    """True once the process has a handler for ``sig`` (``SigIgn``: ignores it), read from
    /proc: a deterministic 'the CLI has started' instead of a sleep."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


def _wait_started(proc: subprocess.Popen[str], deadline_s: float = 20.0) -> None:
    """Wait until the CLI handles SIGTERM (its start-up handlers are in place)."""
    end = time.monotonic() + deadline_s
    while not _caught(proc.pid, signal.SIGTERM):
        assert proc.poll() is None and time.monotonic() < end, "the CLI did not start"
        time.sleep(0.005)


def _wait_running(proc: subprocess.Popen[str], deadline_s: float = 30.0) -> None:
    """Wait until the daemon runs engaged: its READY=1 on the NOTIFY_SOCKET (sent once
    every axis ran with the loader confirming it), not a guess of the start-up time."""
    _wait_started(proc)
    sock, end = _NOTIFY[proc.pid], time.monotonic() + deadline_s
    while True:
        assert proc.poll() is None, "the daemon ended before READY"
        left = end - time.monotonic()
        assert left > 0, "no READY=1 from the daemon"
        sock.settimeout(min(left, 0.5))
        try:
            if b"READY=1" in sock.recv(4096):
                return
        except TimeoutError:
            continue


def _finish(proc: subprocess.Popen[str]) -> tuple[int, dict | None, str]:
    out, err = proc.communicate(timeout=30)
    sock = _NOTIFY.pop(proc.pid, None)
    if sock is not None:
        sock.close()
    try:
        summary = json.loads(out) if out.strip() else None
    except json.JSONDecodeError:
        summary = None
    return proc.returncode, summary, err


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["SIGTERM", "SIGINT", "SIGHUP"])
def test_stop_signal_mid_run_fades_out_and_reports(sig: signal.Signals) -> None:
    proc = _spawn("--duration", "30")
    _wait_running(proc)
    proc.send_signal(sig)
    code, summary, err = _finish(proc)
    assert code == 0, err
    assert "Traceback" not in err
    assert summary is not None and summary["outcome"] == "stopped"
    assert summary["stop_signal"] == sig.name
    assert summary["axes"]["pitch"]["phase"] == "stopped"
    assert any(e["kind"] == "disengaged" for e in summary["events"])


@pytest.mark.timeout(60)
def test_sigusr1_early_is_harmless_and_a_second_sigterm_changes_nothing() -> None:
    proc = _spawn("--duration", "30")
    _wait_started(proc)
    assert _caught(proc.pid, signal.SIGUSR1, "SigIgn")
    proc.send_signal(signal.SIGUSR1)  # during start-up: ignored, not fatal
    _wait_running(proc)
    assert proc.poll() is None
    proc.send_signal(signal.SIGUSR1)  # running: an operator re-arm of a healthy loader
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # inside the fade-out window
    code, summary, err = _finish(proc)
    assert code == 0 and "Traceback" not in err
    assert summary is not None and summary["axes"]["pitch"]["phase"] == "stopped"
    assert "already stopping" in err


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["SIGTERM", "SIGINT", "SIGHUP"])
def test_stop_signal_during_start_up_ends_before_anything_engages(sig: signal.Signals) -> None:
    proc = _spawn("--duration", "30")
    _wait_started(proc)  # the CLI is up: parsing, imports, opening the simulated bus
    proc.send_signal(sig)
    code, summary, err = _finish(proc)
    assert "Traceback" not in err
    assert f"{sig.name} during start-up" in err  # said, whoever caught it
    if summary is None:  # before the daemon took its signals over: nothing was opened
        assert code == 130, err
        assert err.strip().splitlines() == [
            f"loader-rt run: {sig.name} during start-up: stopped before the bus was opened, "
            "nothing engaged"]
    else:  # the daemon was already up: it stopped before engaging
        assert code == 0, err
        assert summary["outcome"] == "stopped" and summary["exit_code"] == 0
        kinds = [e["kind"] for e in summary["events"]]
        assert "running" not in kinds and "ready" not in kinds


def _storm(proc: subprocess.Popen[str], sig: signal.Signals) -> int:
    """Send ``sig`` as fast as possible until the process has exited (or 20 s have
    passed: a child blocked on a full stderr pipe must fail the test, not hang it); the
    count sent."""
    sent = 0
    give_up = time.monotonic() + 20.0
    while proc.poll() is None and time.monotonic() < give_up:
        try:
            os.kill(proc.pid, sig)
        except ProcessLookupError:
            break
        sent += 1
    return sent


def _summary_then_storm(argv: list[str], sig: signal.Signals, done: str, *,
                        on_stdout: bool) -> tuple[int, str, int]:
    """Run ``argv``; once the line holding ``done`` is out (the summary), storm ``sig``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    stream = proc.stdout if on_stdout else proc.stderr
    assert stream is not None
    seen = []
    for line in stream:
        seen.append(line)
        if done in line:
            break
    sent = _storm(proc, sig)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, "".join(seen) + out + err, sent


@pytest.mark.timeout(120)
def test_a_signal_storm_after_the_summary_does_not_change_the_exit_code() -> None:
    argv = [*RUN, "--duration", "0.5"]
    # each storm lands in the teardown after the summary; one run per stop signal (the
    # race they hit is the same: the switch of every handler to SIG_IGN)
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        code, text, sent = _summary_then_storm(argv, sig, '"exit_code"', on_stdout=True)
        assert code == 0, (sig.name, text)
        assert "Traceback" not in text and sent >= 1, sig.name


@pytest.mark.timeout(120)
def test_a_signal_storm_after_the_plant_summary_does_not_change_the_exit_code(
        can_remote_server: Any) -> None:
    argv = [sys.executable, "-m", "loader_rt", "plant", "-i", "remote", "-c",
            can_remote_server.url, "--duration", "0.3"]
    for _ in range(3):
        code, text, sent = _summary_then_storm(argv, signal.SIGTERM, "stopped after",
                                               on_stdout=False)
        assert code == 0, text
        assert "Traceback" not in text and sent >= 1
