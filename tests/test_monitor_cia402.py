"""``loader-rt monitor --protocol cia402`` judges CiA 402 traffic over CANopen against
the profile's ``[cia402]`` rates. The logs come from ``loader-rt run --sim --profile
dms-pitch-cia402`` (the link against the emulated drive, simulated clock: the periods
are exact). The clean log passes the strict gates; defects injected into its frames (a
lost TPDO stream, a dead host, a late SYNC, an EMCY) report exactly those defects."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import pytest
from conftest import refused
from monitor_report import flags, log_frames, monitor_json, one_channel, rewrite_log, sim_log

PROFILE = "dms-pitch-cia402"
STRICT = "late,missed,stopped,e2e,absent"
CIA402 = ("--protocol", "cia402", "--profile", PROFILE)
T_MS = 31.25
HOST = (0x080, 0x201, 0x77F)


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sim_log(tmp_path_factory, PROFILE)


def _monitor(capsys: pytest.CaptureFixture[str], path: Path) -> tuple[int, dict[str, Any]]:
    return monitor_json(capsys, path, "--fail-on", STRICT, *CIA402)




def test_the_daemons_own_cia402_log_is_clean(clean_log: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code, report = _monitor(capsys, clean_log)
    assert (code, flags(report)) == (0, {})
    ch = one_channel(report)
    for name in ("SYNC", "Heartbeat_host127", "RPDO1_node1", "TPDO1_node1", "TPDO2_node1"):
        m = ch["messages"][name]
        assert (m["expected_ms"], m["expected_from"]) == (pytest.approx(T_MS), "profile")
        assert m["period_ms"]["min"] == pytest.approx(T_MS, abs=1e-3)
        assert m["period_ms"]["max"] == pytest.approx(T_MS, abs=1e-3)
    hb = ch["messages"]["Heartbeat_node1"]
    assert hb["expected_ms"] == pytest.approx(10.0)
    # on the drive's 1024 Hz sample grid: 10 or 11 samples apart
    assert hb["period_ms"]["min"] > 9.7 and hb["period_ms"]["max"] < 10.8
    drive = ch["drives"]["1"]
    assert drive == {"axis": "pitch", "nmt": "OPERATIONAL", "state": "OPERATION ENABLED",
                     "emcy": []}
    assert ch["unknown_ids"] == {} and ch["protocol"] == "cia402"
    assert ch["messages"]["SDO_rx_node1"]["count"] == ch["messages"]["SDO_tx_node1"]["count"] > 0


def test_a_lost_tpdo_stream_is_stopped(clean_log: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    t0 = log_frames(clean_log)[0].timestamp
    out = tmp_path / "tpdo.blf"
    rewrite_log(clean_log, out, lambda fs: [m for m in fs if not (
        m.arbitration_id == 0x281 and m.timestamp - t0 > 0.6)])
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (1, {"TPDO2_node1.stopped": 1})


def test_a_dead_host_stops_its_streams_and_the_tpdos(clean_log: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The host's SYNC, RPDO and heartbeat end at 0.6 s with a drive enabled (no SHUTDOWN
    first), and so do the TPDOs its SYNC triggers; the drive's heartbeat goes on."""
    t0 = log_frames(clean_log)[0].timestamp
    out = tmp_path / "dead.blf"
    rewrite_log(clean_log, out, lambda fs: [m for m in fs if not (
        m.arbitration_id in (*HOST, 0x181, 0x281) and m.timestamp - t0 > 0.6)])
    code, report = _monitor(capsys, out)
    assert code == 1
    assert flags(report) == {f"{n}.stopped": 1 for n in (
        "SYNC", "RPDO1_node1", "Heartbeat_host127", "TPDO1_node1", "TPDO2_node1")}


def test_a_host_that_shuts_the_drive_down_ends_its_streams_on_purpose(
        clean_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same cut, the host's last RPDO a SHUTDOWN (controlword 0x0006): no stop."""
    t0 = log_frames(clean_log)[0].timestamp

    def change(fs: list[can.Message]) -> list[can.Message]:
        kept = [m for m in fs if not (m.arbitration_id in (*HOST, 0x181, 0x281)
                                      and m.timestamp - t0 > 0.6)]
        last = max((m for m in kept if m.arbitration_id == 0x201), key=lambda m: m.timestamp)
        last.data = bytearray([0x06, 0x00]) + last.data[2:]
        return kept

    out = tmp_path / "shutdown.blf"
    rewrite_log(clean_log, out, change)
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (0, {})


def test_a_shutdown_long_after_a_lost_tpdo_stream_does_not_excuse_it(
        clean_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """TPDO2 lost at 0.6 s while the run goes on, the host's SHUTDOWN only at its end
    (the daemon's own clean stop, seconds later): TPDO2 is stopped all the same."""
    frames = log_frames(clean_log)
    t0 = frames[0].timestamp
    last_rpdo = max(m.timestamp for m in frames if m.arbitration_id == 0x201)

    def change(fs: list[can.Message]) -> list[can.Message]:
        kept = [m for m in fs if not (m.arbitration_id == 0x281 and m.timestamp - t0 > 0.6)]
        for m in kept:  # the host's last RPDO a SHUTDOWN
            if m.arbitration_id == 0x201 and m.timestamp == last_rpdo:
                m.data = bytearray([0x06, 0x00]) + m.data[2:]
        return kept

    out = tmp_path / "late-shutdown.blf"
    rewrite_log(clean_log, out, change)
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (1, {"TPDO2_node1.stopped": 1})


def test_a_late_sync_and_an_emcy(clean_log: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    """One SYNC 20 ms late (more than 1.5 T after the one before), and an EMCY 0x2310
    from the drive: the late SYNC, and the code named in the drive's report."""
    syncs = [m.timestamp for m in log_frames(clean_log) if m.arbitration_id == 0x080]
    victim = syncs[len(syncs) // 2]

    def change(fs: list[can.Message]) -> list[can.Message]:
        for m in fs:
            if m.arbitration_id == 0x080 and m.timestamp == victim:
                m.timestamp += 0.020
        emcy = can.Message(arbitration_id=0x081, is_extended_id=False,
                           data=bytes([0x10, 0x23, 0x01, 0, 0, 0, 0, 0]),
                           timestamp=victim + 0.001)
        return [*fs, emcy]

    out = tmp_path / "late.blf"
    rewrite_log(clean_log, out, change)
    code, report = _monitor(capsys, out)
    assert code == 1
    assert flags(report) == {"SYNC.late": 1, "SYNC.missed_estimated": 1}
    assert one_channel(report)["drives"]["1"]["emcy"] == [
        "EMCY 0x2310 (continuous over-current)"]


@pytest.mark.parametrize(("argv", "text"), [
    (["--protocol", "cia402"], "needs one of --profile NAME or --config FILE"),
    (["--protocol", "cia402", "--profile", "dms-pitch"], "does not use the CiA 402 protocol"),
    ([*CIA402, "--dbc", "x.dbc"], "--dbc judges the project DBC"),
], ids=["no-profile", "dbc-profile", "dbc"])
def test_bad_input_is_one_line(clean_log: Path, capsys: pytest.CaptureFixture[str],
                               argv: list[str], text: str) -> None:
    err = refused(capsys, ["monitor", str(clean_log), *argv])
    assert text in err, err
