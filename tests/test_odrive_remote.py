"""``loader-rt run`` against ``loader-rt plant --protocol odrive`` in another process,
over python-can-remote on 127.0.0.1: the daemon engages the emulated drive; SIGKILLed,
the drive's own watchdog disarms it (Heartbeat IDLE with WATCHDOG_TIMER_EXPIRED, read
by cantools from ODrive's DBC); a new daemon does not re-arm it by itself."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from typing import Any

import pytest
from conftest import decoded, loader_rt, never_engaged, stop_process, wait_for
from odrive_dbc import DBC

from loader_rt.bus import Frame
from loader_rt.config import BusConfig, load_profile
from loader_rt.odrive import protocol as p
from loader_rt.testing.recorder import BusRecorder

PROFILE = load_profile("dms-pitch-odrive")
DB = DBC[p.Firmware.V0_6]
WATCHDOG = p.WATCHDOG_EXPIRED[p.Firmware.V0_6]


def _odrive_dbc(frame: Frame) -> tuple[str, dict[str, Any]] | None:
    """A frame decoded with ODrive's DBC: (message name, signal values); None if not one."""
    if frame.is_error_frame or frame.is_extended_id:
        return None
    try:
        msg = DB.get_message_by_frame_id(frame.arbitration_id)
    except KeyError:
        return None
    name = msg.name.split("_", 1)[1]
    return name, {} if frame.is_remote_frame else msg.decode(frame.data, decode_choices=False)


def _heartbeats(frames: list[tuple[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    return [v for n, v in frames if n == "Heartbeat"]


@pytest.mark.timeout(120)
def _monitor_judges_the_live_traffic(remote_server: str) -> None:
    """``loader-rt monitor --protocol odrive`` on the live bus, 2 s: every message of the
    profile judged, none absent, no unknown id, no error frame; the host's setpoints at
    the frame rate. Lateness is a real-time figure of this machine (the README's
    figures), not asserted: a loaded runner delays the emulated drive's 1 kHz estimates."""
    mon = subprocess.run(
        [sys.executable, "-m", "loader_rt", "monitor", "--protocol", "odrive", "--profile",
         "dms-pitch-odrive", "-i", "remote", "-c", remote_server, "--duration", "2",
         "--once", "--json", "--fail-on", "absent,errors,e2e"],
        capture_output=True, text=True, timeout=60)
    assert mon.returncode == 0, mon.stderr
    report = json.loads(mon.stdout)["channels"][""]
    assert report["absent"] == [] and report["unknown_ids"] == {}, report
    messages = report["messages"]
    cyclic = {"Axis0_Heartbeat", "Axis0_Get_Encoder_Estimates", "Axis0_Get_Torques",
              "Axis0_Set_Input_Pos"}
    assert cyclic <= set(messages)
    assert all(messages[name]["verdict"] == "judged" for name in cyclic)
    # on-change frames (a re-engage under load sends the gains and Set_Axis_State again)
    # get periods only; every name is one of ODrive's (decoded from the profile's DBC)
    assert all(name.startswith("Axis0_") for name in messages)
    setpoints = messages["Axis0_Set_Input_Pos"]
    assert setpoints["expected_ms"] == pytest.approx(PROFILE.period_s * 1e3)
    assert setpoints["count"] >= 0.8 * 2.0 / PROFILE.period_s  # the frame rate, coarsely


def test_sigkill_the_drive_disarms_and_a_new_daemon_does_not_rearm(remote_server: str) -> None:
    bus_args = ["-i", "remote", "-c", remote_server, "--profile", "dms-pitch-odrive"]
    plant = loader_rt("plant", "--protocol", "odrive", *bus_args)
    daemons: list[subprocess.Popen[str]] = []
    rec: BusRecorder[tuple[str, dict[str, Any]]] = BusRecorder(
        BusConfig(interface="remote", channel=remote_server), _odrive_dbc)
    try:
        daemon = loader_rt("run", *bus_args)
        daemons.append(daemon)
        wait_for("the drive in CLOSED_LOOP_CONTROL",
                 lambda: any(v["Axis_State"] == 8 for v in _heartbeats(decoded(rec))),
                 {"plant": plant, "daemon": daemon}, 40.0)
        _monitor_judges_the_live_traffic(remote_server)
        daemon.send_signal(signal.SIGKILL)  # no goodbye: no IDLE request, no fade
        daemon.wait(10)
        n_kill = len(decoded(rec))
        wait_for("the watchdog's disarm",
                 lambda: any(v["Axis_Error"] & WATCHDOG
                              for v in _heartbeats(decoded(rec)[n_kill:])),
                  {"plant": plant}, 20.0)
        frames = decoded(rec)
        # measured on the drive's own clock: heartbeats (every 10 ms of drive time)
        # between the last setpoint on the bus and the first disarmed heartbeat
        last_sp = max(i for i, (n, _) in enumerate(frames) if n == "Set_Input_Pos")
        after = _heartbeats(frames[last_sp:])
        first = next(i for i, v in enumerate(after) if v["Axis_Error"] & WATCHDOG)
        period_s = 1e-3 * 10  # heartbeat_msg_rate_ms of the profile
        assert first <= round(PROFILE.loader.watchdog_timeout_s / period_s) + 2, first
        assert after[first]["Axis_State"] == p.AxisState.IDLE
        assert all(v["Axis_State"] == 8 for v in after[:first])

        # a new daemon: it finds the drive latched and leaves it so (no Clear_Errors)
        n_new = len(decoded(rec))
        daemon2 = loader_rt("run", *bus_args, "--json", capture=True)
        daemons.append(daemon2)
        frames_2s = round(2.0 / PROFILE.period_s)
        wait_for("the new daemon's setpoints for 2 s of frames",
                 lambda: sum(1 for n, _ in decoded(rec)[n_new:] if n == "Set_Input_Pos")
                 >= frames_2s, {"plant": plant, "daemon2": daemon2}, 40.0)
        new = decoded(rec)[n_new:]
        names = [n for n, _ in new]
        assert "Get_Version" in names and "Set_Controller_Mode" in names  # it started up
        assert "Clear_Errors" not in names
        assert all(v["Axis_Requested_State"] != 8 for n, v in new if n == "Set_Axis_State")
        assert all(v["Axis_State"] == 1 and v["Axis_Error"] & WATCHDOG for v in _heartbeats(new))
        summary = never_engaged(daemon2)
        assert any("WATCHDOG_TIMER_EXPIRED" in e["event"] for e in summary["events"])
    finally:
        for d in daemons:
            stop_process(d)
        stop_process(plant)
        rec.close()
