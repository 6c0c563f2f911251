"""The live monitor as a test rig runs it: a bus must be named, silence is loud,
signals end the run with its report, a lost transport is exit 3, a ``can.player``
replay through python-can-remote loses nothing, and a live cross-process run at
32 Hz (plant, daemon, monitor: three processes on one python-can-remote server)
passes the strict gates."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import uuid
from collections import Counter
from pathlib import Path

import can
import pytest
from conftest import RemoteServer, stop_process, wait_for_frame
from monitor_report import one_channel

from loader_rt.cli import main
from loader_rt.codec import Contract
from loader_rt.messages import FeelConfig

MONITOR = [sys.executable, "-m", "loader_rt", "monitor"]


@pytest.fixture
def can_remote(can_remote_server: RemoteServer) -> tuple[subprocess.Popen[bytes], str]:
    """The shared python-can-remote server (tests/conftest.py) as (process, url)."""
    return can_remote_server.proc, can_remote_server.url


def _wait_for_line(proc: subprocess.Popen[str], needle: str) -> str:
    """Read the monitor's stderr until a line holds ``needle`` (its readiness signal)."""
    assert proc.stderr is not None
    while True:
        line = proc.stderr.readline()
        if not line:
            pytest.fail(f"monitor ended before printing {needle!r}")
        if needle in line:
            return line


# --------------------------------------------------------------------------- naming a bus
def test_no_bus_is_refused(capsys: pytest.CaptureFixture[str],
                           monkeypatch: pytest.MonkeyPatch) -> None:
    # python-can's own configuration is not a way in either
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "somebody-elses-bus")
    assert main(["monitor", "--once", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "no CAN bus given" in err[0] and "-i INTERFACE -c CHANNEL" in err[0]


def test_help_tells_the_truth_about_the_bus(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "fall back to reading from configuration files" not in text
    assert "without LOG refuses to start" in text and "~/.canrc" in text


# --------------------------------------------------------------------------- silence, signals
@pytest.mark.timeout(60)
def test_silent_bus_warns_and_fails_stopped() -> None:
    result = subprocess.run(
        [*MONITOR, "-i", "virtual", "-c", f"silent-{uuid.uuid4().hex}", "--duration", "1.0",
         "--silence-warning", "0.3", "--json", "--fail-on", "stopped"],
        capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 1
    err = result.stderr.splitlines()
    assert err[0].startswith("loader-rt monitor: warning: no CAN frame for ")
    assert err[-1] == "loader-rt monitor: gated condition occurred: stopped"
    report = json.loads(result.stdout)
    assert report["silent"] is True and report["all_channels"]["frames"] == 0


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT],
                         ids=["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_ends_the_live_run_with_its_report(sig: signal.Signals) -> None:
    proc = subprocess.Popen(
        [*MONITOR, "-i", "virtual", "-c", f"sig-{uuid.uuid4().hex}", "--json",
         "--silence-warning", "0.2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_line(proc, "warning: no CAN frame")  # running, and reading the bus
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert json.loads(out)["all_channels"]["frames"] == 0


@pytest.mark.timeout(60)
def test_lost_transport_is_one_line_and_exit_3(
        can_remote: tuple[subprocess.Popen[bytes], str]) -> None:
    server, url = can_remote
    proc = subprocess.Popen([*MONITOR, "-i", "remote", "-c", url, "--json",
                             "--silence-warning", "0.2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_line(proc, "warning: no CAN frame")
        server.terminate()
        server.wait(10)
        out, err = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
    assert proc.returncode == 3
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"loader-rt monitor: error: lost CAN bus 'remote' channel "
                               f"'{url}'")
    assert json.loads(out)["all_channels"]["frames"] == 0  # the report of what was seen comes first


# --------------------------------------------------------------------------- replay, live run
@pytest.mark.timeout(120)
def test_can_player_replay_through_remote_loses_nothing(
        can_remote: tuple[subprocess.Popen[bytes], str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    _, url = can_remote
    log = tmp_path / "clean.blf"
    assert main(["run", "--sim", "--duration", "2.0", "--log", str(log), "--json"]) == 0
    capsys.readouterr()
    with can.LogReader(str(log)) as reader:
        sent = Counter(m.arbitration_id for m in reader)
    proc = subprocess.Popen([*MONITOR, "-i", "remote", "-c", url, "--json",
                             "--silence-warning", "0.2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_line(proc, "warning: no CAN frame")  # connected before the replay starts
        player = subprocess.run([sys.executable, "-m", "can.player", "-i", "remote",
                                 "-c", url, str(log)],
                                capture_output=True, text=True, timeout=60, check=False)
        assert player.returncode == 0, player.stderr
        _wait_for_line(proc, "warning: no CAN frame")  # the replay is over: silence again
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err
    report = json.loads(out)
    contract = Contract()
    for arb_id, n in sent.items():
        msg = one_channel(report)["messages"][contract.message_name(arb_id)]
        assert msg["count"] == n
        assert msg["lost"] == 0 and msg["e2e_errors"] == 0
        # the replay ended before the monitor did: stopped at its last frame, not resumed
        assert [s["resumed_s"] for s in msg["stops"]] in ([], [None])
    assert report["all_channels"]["totals"]["lost"] == 0 and report["all_channels"]["totals"]["e2e"] == 0


@pytest.mark.timeout(120)
def test_live_cross_process_run_at_32_hz(
        can_remote: tuple[subprocess.Popen[bytes], str]) -> None:
    _, url = can_remote
    bus = ["-i", "remote", "-c", url, "--profile", "dms-pitch"]
    # the feel computer first, then the loader: a FeelConfig (the declared rates) reaches
    # the monitor within its 1 s cycle of the monitor's start, before a loader streaming
    # alone could outlast the declaration grace
    daemon = subprocess.Popen([sys.executable, "-m", "loader_rt", "run", *bus, "--json"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant: subprocess.Popen[bytes] | None = None
    try:
        wait_for_frame(url, Contract().frame_id(FeelConfig), [daemon])
        plant = subprocess.Popen([sys.executable, "-m", "loader_rt", "plant", *bus],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        monitor = subprocess.run(
            [*MONITOR, "-i", "remote", "-c", url, "--duration", "4", "--json",
             "--fail-on", "missed,stopped,e2e"],
            capture_output=True, text=True, timeout=60, check=False)
        daemon.send_signal(signal.SIGTERM)
        out, _ = daemon.communicate(timeout=30)
    finally:
        stop_process(daemon)
        if plant is not None:
            stop_process(plant)
    assert monitor.returncode == 0, monitor.stderr
    report = json.loads(monitor.stdout)
    assert one_channel(report)["declared"]["frame_period_ms"] == 31.25
    totals = report["all_channels"]["totals"]
    assert (totals["lost"], totals["stopped"], totals["e2e"]) == (0, 0, 0)
    # late: the monitor may only see the feel computer late when it was late (its own
    # wake-up and compute figures), plus a relay allowance of the loopback server
    summary = json.loads(out)
    own_delay_ms = (summary["wake_latency_us"]["max"] + summary["compute_us"]["max"]) / 1e3
    for name in ("ForceCmd_Pitch", "Control_Pitch", "FeelTiming"):
        msg = one_channel(report)["messages"][name]
        excess_ms = msg["period_ms"]["max"] - 31.25
        if msg["late"]:
            assert excess_ms <= own_delay_ms + 10.0, (name, excess_ms, own_delay_ms)
    if own_delay_ms + 10.0 < 0.5 * 31.25:  # on time, relay allowance included: no late
        assert totals["late"] == 0, report["events"]
