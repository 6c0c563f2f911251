"""The real unit file through the real systemd-analyze, and the notify protocol."""

from __future__ import annotations

import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from loader_rt.runtime.notify import Notifier

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "loader-rt@.service"

needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed"
)


def _verify(path: Path) -> subprocess.CompletedProcess[str]:
    # systemd-analyze verify exits 0 even on parse errors: stderr is the verdict
    return subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(path)],
        capture_output=True, text=True, check=False, timeout=60,
    )


@needs_analyze
def test_unit_verifies_clean_as_an_instance(tmp_path: Path) -> None:
    instance = tmp_path / "loader-rt@dms-pitch.service"
    shutil.copy(UNIT, instance)
    result = _verify(instance)
    assert result.stderr.strip() == "", result.stderr
    assert result.returncode == 0


@needs_analyze
def test_verify_would_catch_a_broken_unit(tmp_path: Path) -> None:
    """The check above can fail: a typo'd directive is reported on stderr."""
    broken = tmp_path / "loader-rt@x.service"
    broken.write_text(UNIT.read_text().replace("TimeoutStopSec=", "TimeoutStopSecs="))
    assert _verify(broken).stderr.strip() != ""


def test_unit_declares_what_the_daemon_relies_on() -> None:
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "CPUSchedulingPolicy=fifo", "LimitMEMLOCK=",
                 "TimerSlackNSec=", "NoNewPrivileges=yes", "ProtectSystem=strict"):
        assert line in text
    exec_start = next(x for x in text.splitlines() if x.startswith("ExecStart="))
    assert "--config /etc/loader-rt/%i.toml" in exec_start


def test_notifier_sends_datagrams_to_notify_socket(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(5)
    try:
        n = Notifier(str(path))
        assert n.enabled
        assert n.ready("engaged")
        assert server.recv(4096) == b"READY=1\nSTATUS=engaged"
        assert n.watchdog()
        assert server.recv(4096) == b"WATCHDOG=1"
        n.close()
    finally:
        server.close()


def test_notifier_is_a_no_op_outside_systemd(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert n.ready() is False
