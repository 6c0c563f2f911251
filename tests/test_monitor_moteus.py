"""``loader-rt monitor --protocol moteus`` judges moteus traffic on CAN FD against the
profile's ``[moteus]`` controllers. The log comes from ``loader-rt run --sim --profile
dms-pitch-moteus`` (the link against the emulated controller, simulated clock: the
periods are exact). The clean log passes the strict gates; defects injected into its
frames (a lost reply stream, a classic frame, a frame that is not register subframes,
a fault reply built with the upstream moteus library's Writer) report exactly those."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import moteus
import moteus.multiplex as mp
import pytest
from conftest import refused
from monitor_report import flags, log_frames, monitor_json, one_channel, rewrite_log, sim_log

PROFILE = "dms-pitch-moteus"
STRICT = "late,missed,stopped,e2e,absent"
MOTEUS = ("--protocol", "moteus", "--profile", PROFILE)
T_MS = 31.25
COMMAND, REPLY = 0x8001, 0x0100  # host 0 -> controller 1 (reply requested); 1 -> 0
R = moteus.Register


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sim_log(tmp_path_factory, PROFILE)


def _monitor(capsys: pytest.CaptureFixture[str], path: Path) -> tuple[int, dict[str, Any]]:
    return monitor_json(capsys, path, "--fail-on", STRICT + ",errors", *MOTEUS)




def _fault_reply(fault: int) -> bytes:
    """A reply in mode 1 with ``fault``, in the documented layout, by moteus' Writer."""
    buf = io.BytesIO()
    w = moteus.protocol.Writer(buf)
    w.write_int8(0x20 | mp.INT8 << 2 | 1)  # reply, int8, one register
    w.write_varuint(R.MODE)
    w.write_int8(1)
    w.write_int8(0x20 | mp.F32 << 2 | 3)  # reply, float32, three registers
    w.write_varuint(R.POSITION)
    for _ in range(3):
        w.write_f32(0.0)
    w.write_int8(0x20 | mp.INT8 << 2 | 3)  # voltage, temperature, fault
    w.write_varuint(R.VOLTAGE)
    w.write_voltage(24.0, mp.INT8)
    w.write_temperature(30.0, mp.INT8)
    w.write_int8(fault)
    data = buf.getvalue()
    return data + b"\x50" * (-len(data) % 4 if len(data) > 8 else 8 - len(data))


def test_the_daemons_own_moteus_log_is_clean(clean_log: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code, report = _monitor(capsys, clean_log)
    assert (code, flags(report)) == (0, {})
    ch = one_channel(report)
    assert ch["protocol"] == "moteus" and ch["unknown_ids"] == {}
    for name in ("Moteus1_Position", "Moteus1_Reply"):
        m = ch["messages"][name]
        assert (m["expected_ms"], m["expected_from"]) == (pytest.approx(T_MS), "profile")
        assert m["period_ms"]["min"] == pytest.approx(T_MS, abs=1e-3)
        assert m["period_ms"]["max"] == pytest.approx(T_MS, abs=1e-3)
    # the run's end: the stop (mode 0) at the deadline after the last frame, answered
    assert ch["controllers"]["1"] == {"axis": "pitch", "mode": "0 stopped", "fault": None,
                                      "faults": []}
    modes = [e["detail"] for e in report["events"] if e.get("kind") == "drive_mode"]
    assert modes == ["none -> 0 stopped", "0 stopped -> 10 position",
                     "10 position -> 0 stopped"]
    assert ch["bus_load_percent"] > 0


def test_a_lost_reply_stream_is_stopped(clean_log: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    t0 = log_frames(clean_log)[0].timestamp  # (the commands go on: the bus is alive)
    out = tmp_path / "replies.blf"
    rewrite_log(clean_log, out, lambda fs: [m for m in fs if not (
        m.arbitration_id == REPLY and m.timestamp - t0 > 0.6)])
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (1, {"Moteus1_Reply.stopped": 1})


def test_a_host_whose_last_command_was_a_stop_ends_its_streams_on_purpose(
        clean_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Commands and replies end at 0.6 s: with a live command last, both are stopped;
    with a stop (mode 0) last, neither is."""
    t0 = log_frames(clean_log)[0].timestamp

    def cut(stop: bool) -> Callable[[list[can.Message]], list[can.Message]]:
        def change(fs: list[can.Message]) -> list[can.Message]:
            # the bus goes on (another device's frame at the end of the log)
            kept = [m for m in fs if m.timestamp - t0 <= 0.6] + [can.Message(
                arbitration_id=0x7FF, is_extended_id=False, data=bytes(8),
                timestamp=fs[-1].timestamp)]
            if stop:
                last = max((m for m in kept if m.arbitration_id == COMMAND),
                           key=lambda m: m.timestamp)
                last.data = bytearray(moteus.Controller(id=1).make_stop(query=True).data)
            return kept
        return change

    out = tmp_path / "cut.blf"
    rewrite_log(clean_log, out, cut(stop=False))
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (1, {"Moteus1_Position.stopped": 1,
                                         "Moteus1_Reply.stopped": 1})
    rewrite_log(clean_log, out, cut(stop=True))
    code, report = _monitor(capsys, out)
    assert (code, flags(report)) == (0, {})


def test_a_classic_frame_garbage_and_a_fault_reply(clean_log: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A classic CAN frame on the command id, a reply that is not register subframes,
    and a fault reply (mode 1, fault 33, by moteus' own Writer): each rejected or named."""
    replies = [m.timestamp for m in log_frames(clean_log) if m.arbitration_id == REPLY]
    t_mid = replies[len(replies) // 2]

    def change(fs: list[can.Message]) -> list[can.Message]:
        extra = [
            can.Message(arbitration_id=COMMAND, is_extended_id=True, data=bytes(8),
                        timestamp=t_mid + 0.002),
            can.Message(arbitration_id=REPLY, is_extended_id=True, is_fd=True,
                        bitrate_switch=True, data=bytes([0x2F, 0xFF, 0xFF]) + bytes(5),
                        timestamp=t_mid + 0.003),
        ]
        for m in fs:
            if m.arbitration_id == REPLY and m.timestamp > t_mid:
                m.data = bytearray(_fault_reply(33))
        return [*fs, *extra]

    out = tmp_path / "bad.blf"
    rewrite_log(clean_log, out, change)
    code, report = _monitor(capsys, out)
    ch = one_channel(report)
    assert ch["messages"]["Moteus1_Position"]["rejected"] == {"classic_on_fd": 1}
    assert ch["messages"]["Moteus1_Reply"]["rejected"] == {"not_subframes": 1}
    assert code == 1  # (--fail-on e2e: the contract failures)
    assert ch["controllers"]["1"]["mode"] == "1 fault"
    assert ch["controllers"]["1"]["faults"] == ["33 motor driver fault"]
    events = [e["detail"] for e in report["events"] if e.get("kind") == "drive_mode"]
    assert "10 position -> 1 fault (33 motor driver fault)" in events


@pytest.mark.parametrize(("argv", "text"), [
    (["--protocol", "moteus"], "needs one of --profile NAME or --config FILE"),
    (["--protocol", "moteus", "--profile", "dms-pitch"], "moteus"),
], ids=["no-profile", "dbc-profile"])
def test_bad_input_is_one_line(clean_log: Path, capsys: pytest.CaptureFixture[str],
                               argv: list[str], text: str) -> None:
    err = refused(capsys, ["monitor", str(clean_log), *argv])
    assert text in err, err
