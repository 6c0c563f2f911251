"""A clean shutdown is announced on the bus (FeelConfig ``Stopped = 1`` after the last
frame), so the monitor's ``stopped`` gate passes it inside a live window and still
fails a feel computer that fell silent without saying so, and a silent bus.

Hand-made streams (real frames from the codec, exact timestamps) for the rule, then
three real processes on one python-can-remote server (plant, daemon, monitor) for the
gate: a clean ``--duration`` end passes ``--fail-on stopped``, a SIGKILLed daemon fails it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from conftest import RemoteServer, stop_process, wait_for_frame
from monitor_report import one_channel

from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.messages import (
    Axis,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    LoaderState,
)
from loader_rt.monitor.analyzer import Analyzer

T = 1 / 32
STATE = LoaderState(Axis.PITCH, 0.0, 0.0, 0.0, engaged=False, mode=CommandMode.LEGACY,
                    fault=False, watchdog_latched=False)


def _config(*, stopped: bool = False) -> FeelConfig:
    return FeelConfig(T, CommandMode.LEGACY, True, False, False, T, stopped=stopped)


def _stream(*, announced: bool, restart_at_s: float | None = None,
            end_s: float = 8.0) -> dict[str, Any]:
    """A 32 Hz feel computer for 2 s that disengages and stops (announcing it or not),
    the loader reporting on to ``end_s``; optionally the feel computer starting again."""
    codec, analyzer = Codec(), Analyzer()

    def feed(msg: object, t: float) -> None:
        arb_id, data = codec.encode(msg)  # type: ignore[arg-type]
        analyzer.feed(arb_id, data, t)

    def feel_frame(k: int, t: float) -> None:
        if k % 32 == 0:
            feed(_config(), t)
        feed(ForceCommand(Axis.PITCH, 0.0), t + 1e-4)
        feed(ControlCommand(Axis.PITCH, ControlRequest.NONE, CommandMode.LEGACY), t + 2e-4)
        feed(FeelTiming(k, 100.0, 50.0, 0, 0), t + 3e-4)

    n_feel = 64
    for k in range(round(end_s / T)):
        t = k * T
        feed(STATE, t)
        restarted = restart_at_s is not None and t >= restart_at_s
        if k < n_feel or restarted:
            feel_frame(k, t)
        elif k == n_feel:  # the last frame: disengage, then (maybe) the announcement
            feed(ControlCommand(Axis.PITCH, ControlRequest.DISENGAGE, CommandMode.LEGACY),
                 t + 2e-4)
            if announced:
                feed(_config(stopped=True), t + 4e-4)
    analyzer.finish()
    return analyzer.report()


def test_an_announced_shutdown_is_not_a_stop() -> None:
    report = _stream(announced=True)
    assert report["all_channels"]["totals"]["stopped"] == 0, report["events"]
    assert any(e["kind"] == "shutdown" for e in report["events"])
    # the loader's states go on and are still judged
    assert one_channel(report)["messages"]["LoaderState_Pitch"]["count"] == 256


def test_a_silent_feel_computer_is_a_stop() -> None:
    report = _stream(announced=False)
    stopped = {n for n, m in one_channel(report)["messages"].items() if m["stopped"]}
    assert {"FeelTiming", "FeelConfig"} <= stopped  # the axis-less streams: nobody ended them
    assert "ForceCmd_Pitch" not in stopped  # the disengaged axis's commands ended on purpose


def test_a_restart_after_the_announcement_is_not_a_stop_and_is_judged_again() -> None:
    report = _stream(announced=True, restart_at_s=5.0, end_s=7.0)
    assert report["all_channels"]["totals"]["stopped"] == 0, report["events"]
    assert one_channel(report)["messages"]["FeelTiming"]["count"] == 64 + 64  # judged on both sides
    # the same gap without the announcement is a stop of every axis-less stream
    assert _stream(announced=False, restart_at_s=5.0, end_s=7.0)["all_channels"]["totals"]["stopped"] >= 2


def test_a_silent_bus_still_fails_stopped(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"shutdown-silent-{uuid.uuid4().hex}"
    code = main(["monitor", "-i", "virtual", "-c", channel, "--duration", "0.3", "--json",
                 "--fail-on", "stopped", "--silence-warning", "0.1"])
    assert code == 1
    assert "stopped" in capsys.readouterr().err


# ----------------------------------------------------------------------------- processes
def _read_until(stream: Any, needle: str) -> None:
    while True:
        line = stream.readline()
        if not line:
            pytest.fail(f"ended before printing {needle!r}")
        if needle in line:
            return


def _live(url: str, tmp_path: Path, *,
          kill_daemon: bool) -> tuple[subprocess.CompletedProcess[str], int]:
    """Monitor a 4 s daemon run and a plant (or a daemon SIGKILLed once engaged); the monitor
    watches 4.5 s more after the daemon ended (FeelConfig's 1 s cycle x 3.5 stop cycles)."""
    bus = ["-i", "remote", "-c", url, "--profile", "dms-pitch"]
    monitor = subprocess.Popen(
        [sys.executable, "-m", "loader_rt", "monitor", "-i", "remote", "-c", url, "--json",
         "--fail-on", "stopped,missed,e2e", "--silence-warning", "0.2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant = daemon = None
    try:
        _read_until(monitor.stderr, "warning: no CAN frame")  # connected, reading the bus
        # the feel computer first: the monitor has its declaration (FeelConfig, in its
        # first frame) before the loader's first state, whatever the machine's load (a
        # loader streaming alone for longer than the declaration grace would be judged
        # against the DBC's 1 ms cycle)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "loader_rt", "run", *bus, "--json",
             *(() if kill_daemon else ("--duration", "4"))],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_for_frame(url, Codec().frame_id(FeelConfig), [daemon])
        plant_err = tmp_path / "plant.err"
        with plant_err.open("w") as err_file:
            plant = subprocess.Popen([sys.executable, "-m", "loader_rt", "plant", *bus],
                                     stdout=subprocess.DEVNULL, stderr=err_file)
        if kill_daemon:
            deadline = time.monotonic() + 30
            while True:  # engaged: the plant reports commands
                assert daemon.poll() is None and time.monotonic() < deadline
                if _engaged_seen(url):
                    break
            daemon.kill()
        daemon.communicate(timeout=30)
        time.sleep(4.5)  # the observation window after the daemon's end, not a wait
        monitor.send_signal(signal.SIGINT)
        out, err = monitor.communicate(timeout=30)
    finally:
        for p in (daemon, plant, monitor):
            if p is not None:
                stop_process(p)
    assert daemon is not None
    return subprocess.CompletedProcess(monitor.args, monitor.returncode, out, err), \
        daemon.returncode


def _engaged_seen(url: str) -> bool:
    """True once a LoaderState on the bus says Engaged (read with python-can-remote)."""
    import can

    codec = Codec()
    with can.Bus(interface="remote", channel=url) as bus:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            frame = bus.recv(0.2)
            if frame is None:
                continue
            msg = codec.decode(frame.arbitration_id, bytes(frame.data))
            if isinstance(msg, LoaderState) and msg.engaged:
                return True
    return False


@pytest.mark.timeout(120)
def test_a_clean_daemon_shutdown_in_a_live_window_passes_the_stopped_gate(
        can_remote_server: RemoteServer, tmp_path: Path) -> None:
    monitor, daemon_code = _live(can_remote_server.url, tmp_path, kill_daemon=False)
    assert daemon_code == 0
    assert monitor.returncode == 0, monitor.stderr
    report = json.loads(monitor.stdout)
    assert report["all_channels"]["totals"]["stopped"] == 0
    assert one_channel(report)["messages"]["FeelTiming"]["count"] >= 64  # 2 s at 32 Hz in the window
    assert any(e["kind"] == "shutdown" for e in report["events"])


@pytest.mark.timeout(120)
def test_a_killed_daemon_in_a_live_window_fails_the_stopped_gate(
        can_remote_server: RemoteServer, tmp_path: Path) -> None:
    monitor, daemon_code = _live(can_remote_server.url, tmp_path, kill_daemon=True)
    assert daemon_code == -signal.SIGKILL
    assert monitor.returncode == 1, monitor.stderr
    report = json.loads(monitor.stdout)
    stopped = {n for n, m in one_channel(report)["messages"].items() if m["stopped"]}
    assert "FeelTiming" in stopped and not any(e["kind"] == "shutdown" for e in report["events"])
