"""The real unit file through the real systemd-analyze, and the notify protocol."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import sys
import textwrap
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


def _security(path: Path) -> subprocess.CompletedProcess[str] | None:
    """``systemd-analyze security --offline=yes`` of a unit file (None: not supported)."""
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", "--no-pager", str(path)],
        capture_output=True, text=True, check=False, timeout=60,
    )
    if "Overall exposure level" not in result.stdout:
        return None
    return result


def _flagged(report: str) -> set[str]:
    """The settings ``systemd-analyze security`` marks as exposed (the ✗ rows)."""
    return {line.split()[1] for line in report.splitlines() if line.startswith("✗")}


HARDENED = ("ProtectKernelLogs=", "ProtectProc=", "PrivateMounts=", "MemoryDenyWriteExecute=",
            "IPAddressDeny=", "UMask=", "SystemCallFilter=~@clock", "SystemCallFilter=~@debug",
            "SystemCallFilter=~@module", "SystemCallFilter=~@mount", "SystemCallFilter=~@obsolete",
            "SystemCallFilter=~@privileged", "SystemCallFilter=~@raw-io",
            "SystemCallFilter=~@reboot", "SystemCallFilter=~@swap",
            "SystemCallFilter=~@cpu-emulation", "RestrictSUIDSGID=",
            "CapabilityBoundingSet=~CAP_NET_(BIND_SERVICE|BROADCAST|RAW)")
#: flagged on purpose, each explained in the unit: CAN, SCHED_FIFO, mlockall, devices
ACCEPTED = {"SystemCallFilter=~@resources", "RootDirectory=/RootImage=", "AmbientCapabilities=",
            "PrivateDevices=", "CapabilityBoundingSet=~CAP_IPC_LOCK",
            "RestrictAddressFamilies=~AF_NETLINK", "RestrictAddressFamilies=~AF_UNIX",
            "RestrictAddressFamilies=~…", "RestrictAddressFamilies=~AF_(INET|INET6)",
            "RestrictRealtime=", "CapabilityBoundingSet=~CAP_SYS_(NICE|RESOURCE)",
            "ProcSubset=", "PrivateNetwork=", "PrivateUsers=", "DeviceAllow="}


@needs_analyze
def test_security_flags_only_what_can_access_needs(tmp_path: Path) -> None:
    instance = tmp_path / "loader-rt@dms-pitch.service"
    shutil.copy(UNIT, instance)
    result = _security(instance)
    if result is None:
        pytest.skip("systemd-analyze security --offline not supported here")
    flagged = _flagged(result.stdout)
    assert not flagged & set(HARDENED), flagged & set(HARDENED)
    assert flagged <= ACCEPTED, flagged - ACCEPTED
    level = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout)
    assert level is not None and float(level.group(1)) <= 2.5, result.stdout[-200:]


@needs_analyze
def test_security_check_would_catch_a_dropped_setting(tmp_path: Path) -> None:
    """The check above can fail: without ProtectKernelLogs the report flags it."""
    weaker = tmp_path / "loader-rt@x.service"
    weaker.write_text(UNIT.read_text().replace("ProtectKernelLogs=yes\n", ""))
    result = _security(weaker)
    if result is None:
        pytest.skip("systemd-analyze security --offline not supported here")
    assert "ProtectKernelLogs=" in _flagged(result.stdout)


MDWE_CHILD = textwrap.dedent("""
    import ctypes, mmap, sys
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1
    if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
        sys.exit(77)  # kernel without PR_SET_MDWE (Linux < 6.3)
    try:  # the guard is on: a writable + executable mapping is refused
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        sys.exit(78)
    except PermissionError:
        pass
    from loader_rt.cli import main  # everything (numpy, cantools, python-can) loads after
    sys.exit(main(["run", "--sim", "--duration", "0.5", "--json"]))
""")


def test_daemon_runs_with_memory_deny_write_execute() -> None:
    """MemoryDenyWriteExecute=yes is safe: the daemon runs under the kernel's own
    W^X guard (PR_SET_MDWE, what systemd uses where the kernel has it)."""
    proc = subprocess.run([sys.executable, "-c", MDWE_CHILD], capture_output=True, text=True,
                          timeout=120, check=False)
    if proc.returncode == 77:
        pytest.skip("kernel without PR_SET_MDWE")
    assert proc.returncode != 78, "PR_SET_MDWE did not refuse a W+X mapping"
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert '"frames"' in proc.stdout


def test_unit_documents_sighup_and_has_no_reload() -> None:
    text = UNIT.read_text()
    assert not any(line.startswith("ExecReload=") for line in text.splitlines())
    assert "SIGHUP" in text and "systemctl restart" in text
    assert "IPAddressAllow=localhost" in text  # how to allow a python-can-remote bus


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
