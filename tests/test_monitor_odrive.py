"""Issue 20: ``loader-rt monitor --protocol odrive`` judges ODrive CANSimple traffic.

The logs come from ``loader-rt run --sim --profile dms-pitch-odrive`` (the link against
the emulated drive, simulated clock: the periods are exact). The clean log passes the
strict gates; defects injected into the frames read back (a dropped setpoint stream, a
late Heartbeat) report exactly those defects. Every frame of the log is also decoded
with ODrive's own DBC (cantools, ``odrive-can``): the names the monitor reports and the
Heartbeat states it reads are the upstream file's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import pytest
from conftest import refused
from monitor_report import flags, monitor_json, one_channel, sim_log
from odrive_dbc import DBC

from loader_rt.config import load_profile
from loader_rt.monitor.analyzer import Analyzer
from loader_rt.monitor.sources import log_frames
from loader_rt.odrive.config import odrive_config
from loader_rt.odrive.contract import OdriveContract
from loader_rt.odrive.protocol import Firmware

PROFILE = "dms-pitch-odrive"
STRICT = "late,missed,stopped,e2e,absent"
ODRIVE = ("--protocol", "odrive", "--profile", PROFILE)


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sim_log(tmp_path_factory, PROFILE)


def _monitor(capsys: pytest.CaptureFixture[str], path: Path,
             *extra: str) -> tuple[int, dict[str, Any]]:
    return monitor_json(capsys, path, "--fail-on", STRICT, *ODRIVE, *extra)


def _rewrite(src: Path, dst: Path, keep) -> None:  # type: ignore[no-untyped-def]
    """``src``'s frames through ``keep(msg) -> msg | None`` into ``dst`` (python-can's
    own BLF writer)."""
    with can.BLFWriter(str(dst)) as writer:
        for msg in can.LogReader(str(src)):
            out = keep(msg)
            if out is not None:
                writer.on_message_received(out)


def test_the_daemons_own_odrive_log_is_clean(clean_log: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code, report = _monitor(capsys, clean_log)
    assert code == 0, flags(report)
    assert flags(report) == {}
    ch = one_channel(report)
    T_ms = load_profile(PROFILE).period_s * 1e3
    od = odrive_config(load_profile(PROFILE)).axes
    (axis,) = od.values()
    n = axis.node_id
    expected = {f"Axis{n}_Set_Input_Pos": T_ms,
                f"Axis{n}_Heartbeat": float(axis.heartbeat_msg_rate_ms),
                f"Axis{n}_Get_Encoder_Estimates": float(axis.encoder_msg_rate_ms),
                f"Axis{n}_Get_Torques": float(axis.torque_msg_rate_ms)}
    for name, period_ms in expected.items():
        m = ch["messages"][name]
        assert (m["expected_ms"], m["expected_from"]) == (pytest.approx(period_ms), "profile")
        # simulated clock: every period is the configured one, to the log's resolution
        assert m["period_ms"]["max"] == pytest.approx(period_ms, abs=1e-3)
        assert m["period_ms"]["min"] == pytest.approx(period_ms, abs=1e-3)
    assert ch["drives"][str(n)]["axis_state"] == "CLOSED_LOOP_CONTROL"
    assert ch["drives"][str(n)]["axis_error"] == "NONE"
    assert ch["unknown_ids"] == {}
    assert ch["protocol"] == "odrive"


def test_the_monitor_reads_the_log_as_odrives_own_dbc_does(clean_log: Path) -> None:
    """Names, ids and Heartbeat states against ``odrive-cansimple-0.6.10.dbc``."""
    profile = load_profile(PROFILE)
    contract = OdriveContract(odrive_config(profile), profile.period_s)
    analyzer = Analyzer(contract)
    db = DBC[Firmware.V0_6]
    states = []
    for frame in log_frames(clean_log):
        analyzer.feed_frame(frame)
        if frame.is_remote:
            continue
        up = db.get_message_by_frame_id(frame.arbitration_id)
        stats = analyzer.primary.messages[frame.arbitration_id]
        assert stats.name == up.name  # ODrive's DBC names node 0's messages Axis0_*
        if up.name == "Axis0_Heartbeat":
            states.append(up.decode(frame.data, decode_choices=False)["Axis_State"])
    analyzer.finish()
    drive = analyzer.report()["channels"][""]["drives"]["0"] if "" in \
        analyzer.channels else one_channel(analyzer.report())["drives"]["0"]
    assert drive["heartbeats"] == len(states)
    assert states[-1] == 8 and drive["axis_state"] == "CLOSED_LOOP_CONTROL"


def test_a_dropped_setpoint_stream_is_stopped(clean_log: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """The host's Set_Input_Pos ends at 0.5 s while the drive goes on: stopped, at the
    last setpoint; nothing else."""
    frames = list(can.LogReader(str(clean_log)))
    t0 = frames[0].timestamp
    setpoint = 0 << 5 | 0x0C
    cut = tmp_path / "dropped.blf"
    _rewrite(clean_log, cut, lambda m: None if m.arbitration_id == setpoint
             and m.timestamp - t0 > 0.5 else m)
    code, report = _monitor(capsys, cut)
    assert code == 1
    assert flags(report) == {"Axis0_Set_Input_Pos.stopped": 1}
    stops = one_channel(report)["messages"]["Axis0_Set_Input_Pos"]["stops"]
    last = max(m.timestamp for m in frames if m.arbitration_id == setpoint
               and m.timestamp - t0 <= 0.5)
    assert stops == [{"stopped_s": pytest.approx(last, abs=1e-6), "resumed_s": None}]


def test_a_late_heartbeat_is_late(clean_log: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """One Heartbeat 8 ms late (18 ms after the one before: more than 1.5 x 10 ms): one
    late Heartbeat, and the next one (2 ms after it) is not. CANSimple has no counter, so
    the 18 ms gap is also estimated as one missed frame (round(18 / 10) - 1)."""
    heartbeat = 0 << 5 | 0x01
    beats = [m.timestamp for m in can.LogReader(str(clean_log))
             if m.arbitration_id == heartbeat]
    victim = beats[len(beats) // 2]

    def delay(m: can.Message) -> can.Message:
        if m.arbitration_id == heartbeat and m.timestamp == victim:
            m.timestamp += 0.008
        return m

    frames = sorted((delay(m) for m in can.LogReader(str(clean_log))),
                    key=lambda m: m.timestamp)
    late = tmp_path / "late.blf"
    with can.BLFWriter(str(late)) as writer:
        for m in frames:
            writer.on_message_received(m)
    code, report = _monitor(capsys, late)
    assert code == 1
    assert flags(report) == {"Axis0_Heartbeat.late": 1, "Axis0_Heartbeat.missed_estimated": 1}
    hb = one_channel(report)["messages"]["Axis0_Heartbeat"]
    assert hb["late_times_s"] == [pytest.approx(victim + 0.008, abs=1e-6)]
    assert hb["period_ms"]["max"] == pytest.approx(18.0, abs=1e-3)


def test_a_host_that_asks_for_idle_ends_its_setpoints_on_purpose(
        clean_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same cut, with the host's Set_Axis_State(IDLE) after the last setpoint: a
    clean stop, not a stopped stream."""
    frames = list(can.LogReader(str(clean_log)))
    t0 = frames[0].timestamp
    setpoint = 0 << 5 | 0x0C
    last = max(m.timestamp for m in frames if m.arbitration_id == setpoint
               and m.timestamp - t0 <= 0.5)
    idle = can.Message(arbitration_id=0 << 5 | 0x07, is_extended_id=False,
                       data=(1).to_bytes(4, "little") + bytes(4), timestamp=last + 0.001)
    kept = [m for m in frames if not (m.arbitration_id == setpoint and m.timestamp > last)]
    out = tmp_path / "idle.blf"
    with can.BLFWriter(str(out)) as writer:
        for m in sorted([*kept, idle], key=lambda m: m.timestamp):
            writer.on_message_received(m)
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (0, {})


@pytest.mark.parametrize(("argv", "text"), [
    (["--protocol", "odrive"], "needs one of --profile NAME or --config FILE"),
    (["--protocol", "odrive", "--profile", "dms-pitch"], "does not use the ODrive protocol"),
    (["--profile", PROFILE], "give them with --protocol odrive"),
    (["--protocol", "odrive", "--profile", "nope"], "unknown profile 'nope'"),
    ([*ODRIVE, "--dbc", "x.dbc"], "--dbc judges the project DBC"),
    ([*ODRIVE, "--cycle", "Heartbeat=10"], "has no message 'Heartbeat'"),
], ids=["no-profile", "dbc-profile", "profile-without-protocol", "unknown", "dbc",
        "cycle-name"])
def test_bad_input_is_one_line(clean_log: Path, capsys: pytest.CaptureFixture[str],
                               argv: list[str], text: str) -> None:
    err = refused(capsys, ["monitor", str(clean_log), *argv])
    assert text in err, err
