"""Logs made by other tools: python-can's own test logs (Vector ASC/BLF, PEAK TRC, a
gzip-compressed ASC) and a candump log written here, read without a traceback and
counted exactly as ``can.LogReader`` counts them; ``-`` reads a log from stdin."""

from __future__ import annotations

import gzip
import io
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest
from monitor_report import one_channel

from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.monitor.sources import log_frames

DATA = Path(__file__).parent / "data" / "python-can"
LOGS = sorted(p for p in DATA.iterdir() if p.suffix in (".asc", ".blf", ".trc", ".gz"))


def reference_counts(path: Path) -> dict[str, int]:
    """Frame kinds as python-can itself reads the file (``.gz`` decompressed here)."""
    if path.suffix == ".gz":
        assert path.with_suffix("").suffix == ".asc"
        with gzip.open(path) as raw, io.TextIOWrapper(raw, "utf-8") as text:
            messages = list(can.ASCReader(text))
    else:
        with can.LogReader(str(path)) as reader:
            messages = list(reader)
    return {
        "frames": len(messages),
        "error_frames": sum(m.is_error_frame for m in messages),
        "remote": sum(m.is_remote_frame and not m.is_error_frame for m in messages),
        "channels": len({str(m.channel) for m in messages if not m.is_error_frame}
                        | {str(m.channel) for m in messages if m.is_error_frame}),
    }


def test_the_copied_logs_are_there() -> None:
    assert len(LOGS) >= 10
    assert (DATA / "LICENSE.txt").read_text("utf-8").startswith(
        "                   GNU LESSER GENERAL PUBLIC LICENSE")


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name)
def test_third_party_log_reads_and_counts_match(capsys: pytest.CaptureFixture[str],
                                                path: Path) -> None:
    code = main(["monitor", str(path), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Traceback" not in captured.err
    report = json.loads(captured.out)
    want = reference_counts(path)
    assert report["all_channels"]["frames"] == want["frames"]
    assert report["all_channels"]["totals"]["errors"] == want["error_frames"]
    assert report["all_channels"]["totals"]["remote"] == want["remote"]
    assert len(report["channels"]) == want["channels"]
    for ch in report["channels"].values():
        # remote and error frames are never E2E errors (only data frames on a DBC id
        # are judged: logfile.asc has a 8-byte data frame on Control_Pitch's id, and a
        # CAN FD frame on a DBC id, named fd_on_classic rather than a wrong length)
        assert ch["totals"]["e2e"] == sum(m["rejected"].get("length", 0)
                                          + m["rejected"].get("fd_on_classic", 0)
                                          for m in ch["messages"].values())
        assert ch["data_frames"] + sum(ch["remote_frames"].values()) + ch["error_frames"] \
            == ch["frames"]


def test_multi_channel_vector_log_is_not_merged(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", str(DATA / "logfile.asc"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["channels"]) == 5
    ids = {k for ch in report["channels"].values() for k in ch["unknown_ids"]}
    # extended ids are marked and never merged with a standard id of the same number
    assert any(k.endswith("x") for k in ids) and any(not k.endswith("x") for k in ids)
    for ch in report["channels"].values():
        assert ch["bus_load_percent"] < 100.0


def test_log_from_stdin(tmp_path: Path) -> None:
    for path in (DATA / "logfile.asc", DATA / "test_CanMessage.asc.gz",
                 DATA / "test_CanMessage_V2_1.trc", DATA / "test_CanMessage2.blf"):
        result = subprocess.run(
            [sys.executable, "-m", "loader_rt", "monitor", "-", "--json"],
            input=path.read_bytes(), capture_output=True, timeout=60, check=False)
        assert result.returncode == 0, (path.name, result.stderr)
        report = json.loads(result.stdout)
        assert report["all_channels"]["frames"] == reference_counts(path)["frames"], path.name


def test_stdin_that_is_not_a_log_is_one_line() -> None:
    result = subprocess.run([sys.executable, "-m", "loader_rt", "monitor", "-"],
                            input=b"hello world\n", capture_output=True, timeout=60,
                            check=False)
    assert result.returncode == 2
    err = result.stderr.decode().strip().splitlines()
    assert len(err) == 1 and "cannot tell the log format of standard input" in err[0]


# --------------------------------------------------------------------------- candump
def write_candump(path: Path) -> list[tuple[str, int, bool]]:
    """A candump -l log written by hand (not by python-can), our frames among foreign
    ones: ``(kind, id, extended)`` of each line."""
    codec = Codec()
    lines, kinds = [], []
    t = 1_700_000_000.0
    for k in range(60):
        state = LoaderState(Axis.PITCH, 0.001 * k, 0.0, 1.0, True, CommandMode.LEGACY,
                            False, False)
        arb_id, data = codec.encode(state)
        lines.append(f"({t + k * 0.001:.6f}) can0 {arb_id:03X}#{data.hex().upper()}")
        kinds.append(("data", arb_id, False))
        if k % 20 == 5:
            lines.append(f"({t + k * 0.001 + 0.0002:.6f}) can0 18FF00FE#0102030405060708")
            kinds.append(("data", 0x18FF00FE, True))
            lines.append(f"({t + k * 0.001 + 0.0003:.6f}) can0 100#0102")  # std id, not ext
            kinds.append(("data", 0x100, False))
        if k % 20 == 9:
            lines.append(f"({t + k * 0.001 + 0.0004:.6f}) can0 7DF#R")
            kinds.append(("remote", 0x7DF, False))
    path.write_text("\n".join(lines) + "\n", "ascii")
    return kinds


def test_candump_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "vehicle.log"
    kinds = write_candump(path)
    assert len(list(log_frames(path))) == len(kinds) == reference_counts(path)["frames"]
    assert main(["monitor", str(path), "--json", "--fail-on", "late,missed,stopped"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["all_channels"]["frames"] == len(kinds)
    assert one_channel(report)["remote_frames"] == {"0x7DF": 3}
    state = one_channel(report)["messages"]["LoaderState_Pitch"]
    # 60 valid frames plus 3 two-byte frames on the same standard id: length errors
    assert state["count"] == 63 and state["rejected"] == {"length": 3}
    assert state["lost"] == 0
    assert one_channel(report)["unknown_ids"] == {"0x18FF00FEx": 3}
    # gzip it: the same result
    gz = tmp_path / "vehicle.log.gz"
    gz.write_bytes(gzip.compress(path.read_bytes()))
    assert main(["monitor", str(gz), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["all_channels"]["frames"] == len(kinds)


def test_id_and_filter_restrict_the_analysis(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "vehicle.log"
    kinds = write_candump(path)
    assert main(["monitor", str(path), "--json", "--id", "18FF00FEx"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert one_channel(report)["messages"] == {} and one_channel(report)["unknown_ids"] == {"0x18FF00FEx": 3}
    assert one_channel(report)["filtered_out"] == len(kinds) - 3
    # python-can filter syntax: 100:7FF keeps id 0x100 (standard and extended alike)
    assert main(["monitor", str(path), "--json", "--filter", "100:7FF"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(one_channel(report)["messages"]) == {"LoaderState_Pitch"}
    assert one_channel(report)["filtered_out"] == 3 + 3  # the extended and the remote frames
    # ~ inverts: everything but 0x100
    assert main(["monitor", str(path), "--json", "--filter", "100~7FF"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert one_channel(report)["messages"] == {}


@pytest.mark.parametrize(("argv", "message"), [
    (["--id", "0x1000"], "mark an extended id with x"),
    (["--id", "zz"], "not a hex number"),
    (["--filter", "100"], "expected <can_id>:<can_mask>"),
    (["--cycle", "ForceCmd_Pitch"], "expected NAME=MS"),
    (["--cycle", "NoSuchMessage=10"], "no message 'NoSuchMessage'"),
    (["-c", "can9"], "no frames on that channel"),
], ids=["id-too-big", "id-not-hex", "filter-no-mask", "cycle-no-ms", "cycle-unknown",
        "channel-not-in-log"])
def test_bad_selection_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   argv: list[str], message: str) -> None:
    path = tmp_path / "vehicle.log"
    write_candump(path)
    assert main(["monitor", str(path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
