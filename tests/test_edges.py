"""Bounded and honest at the edges (issue 22): every hostile input of the issue's probes
is a one-line refusal or bounded behaviour, truncated logs are found, and the
monitor's figures are what they say. Real subprocesses where a traceback, a signal or
memory is the point."""

from __future__ import annotations

import asyncio
import gzip
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from monitor_report import monitor_json, one_channel

from loader_rt.bus import open_log_writer, read_log
from loader_rt.codec import Codec
from loader_rt.config import MAX_TOML_DEPTH, load_config, load_profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.monitor.analyzer import Analyzer
from loader_rt.plant import pilot
from loader_rt.plant.pilot import parse_input
from loader_rt.runtime.daemon import SIM_LOG_CHANNEL, TRACE_WINDOW_S, RunOptions, run

CLI = [sys.executable, "-m", "loader_rt"]


def _cli(*argv: str, stdin: object = None, timeout: float = 120,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=timeout,
                          stdin=stdin, env=env)  # type: ignore[arg-type]


def _one_line_refusal(proc: subprocess.CompletedProcess[str], names: str) -> None:
    """Exit 2, one line on stderr naming ``names``, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert names in lines[0], lines[0]


# --------------------------------------------------------------------------- inputs

@pytest.mark.parametrize("argv", [
    ["run", "--sim", "--input", "csv:/dev/zero"],
    ["plant", "-i", "virtual", "-c", "edges", "--input", "csv:/dev/zero", "--duration", "1"],
], ids=["run", "plant"])
def test_csv_pilot_from_dev_zero_is_refused_before_reading(argv: list[str]) -> None:
    _one_line_refusal(_cli(*argv), "--input csv file '/dev/zero' is not a regular file")


def test_csv_pilot_bounds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    long_line = tmp_path / "long.csv"
    long_line.write_text("time_s,force_n\n0," + "1" * 2000 + "\n")
    with pytest.raises(ConfigError, match="line 2 is 2002 characters"):
        parse_input(f"csv:{long_line}")
    monkeypatch.setattr(pilot, "MAX_PROFILE_ROWS", 10)
    many = tmp_path / "many.csv"
    many.write_text("time_s,force_n\n" + "".join(f"{i},{i}\n" for i in range(11)))
    with pytest.raises(ConfigError, match=r"11 rows \(at most 10\)"):
        parse_input(f"csv:{many}")
    monkeypatch.setattr(pilot, "MAX_PROFILE_BYTES", 20)
    with pytest.raises(ConfigError, match="at most 20"):
        parse_input(f"csv:{many}")


@pytest.mark.parametrize("text", [
    "a = " + "[" * 500 + "]" * 500,
    "a = " + "{b = " * 500 + "1" + "}" * 500,
    "[" + ".".join(["a"] * 500) + "]\nx = 1",
], ids=["arrays", "inline-tables", "dotted-tables"])
def test_toml_nested_500_deep_is_one_line(tmp_path: Path, text: str) -> None:
    path = tmp_path / "deep.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=f"nested deeper than {MAX_TOML_DEPTH} levels"):
        load_config(path)
    _one_line_refusal(_cli("run", "--sim", "--config", str(path)), "nested deeper")


@pytest.mark.parametrize(("argv", "names"), [
    (["run", "--sim", "--duration", "1e308"], "--duration must be at most 1e+09"),
    (["plant", "-i", "virtual", "-c", "x", "--duration", "1e308"], "--duration"),
    (["run", "--sim", "--switch-mode-at", "inf"], "--switch-mode-at"),
    (["plant", "-i", "virtual", "-c", "x", "--inner-rate", "1e6"],
     "--inner-rate (loader.inner_rate_hz)"),
    (["analyze", "step", "--mass", "1", "--damping", "60", "--gradient", "1751", "--period",
      "0.03125", "--samples", "100000000"], "--samples must be at most 200000"),
    (["analyze", "step", "--mass", "1e300", "--damping", "60", "--gradient", "1751",
      "--period", "0.03125"], "--mass must be in (0, 1000] kg"),
    (["analyze", "charts", "--out", "/proc/charts"], "--out /proc/charts: cannot write"),
    (["monitor", "--interval", "1e-9", "x.blf"], "--interval must be >= 0.1"),
    (["monitor", "--refresh", "1e9", "x.blf"], "--refresh must be at most 30"),
    (["bench", "frame", "--frames", "1000000000000"], "--frames"),
], ids=["run-duration", "plant-duration", "switch-mode-at", "inner-rate", "samples", "mass",
        "charts-proc", "interval", "refresh", "bench-frames"])
def test_numbers_out_of_what_the_machine_honours_are_one_line(argv: list[str],
                                                              names: str) -> None:
    _one_line_refusal(_cli(*argv), names)


def test_monitor_stdin_dev_zero_is_refused_from_its_first_bytes() -> None:
    with open("/dev/zero", "rb") as zero:
        _one_line_refusal(_cli("monitor", "-", stdin=zero), "cannot tell the log format")


def test_gzip_of_one_endless_line_is_refused_not_spooled(tmp_path: Path) -> None:
    """A small .gz inflating to 64 MiB of one line: refused at its 4097th byte, no temp file."""
    bomb = tmp_path / "bomb.log.gz"
    with gzip.open(bomb, "wb") as f:
        f.write(b"(1.0) can0 " + b"1" * (64 << 20))
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch)}
    proc = _cli("monitor", str(bomb), env=env)
    _one_line_refusal(proc, "longer than 4096 bytes")
    assert not any(scratch.iterdir())


def test_stdin_gz_log_is_streamed_without_temp_files(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    asyncio.run(run(load_profile("dms-pitch"), RunOptions(
        sim=True, simulated_clock=True, duration_s=1.0, log_path=log), say=lambda t: None))
    packed = gzip.compress(log.read_bytes())
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    proc = subprocess.run([*CLI, "monitor", "-", "--json"], input=packed, capture_output=True,
                          timeout=120, env={**os.environ, "TMPDIR": str(scratch)})
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["all_channels"]["frames"] == sum(1 for _ in read_log(log))
    assert report["truncated"] is None
    assert not any(scratch.iterdir())


def test_long_simulated_run_keeps_bounded_memory_and_stops_on_sigterm(tmp_path: Path) -> None:
    """--duration 1e9 on three-axis-1khz: the trace window does not grow with the
    duration (a 1e9-s ring was a MemoryError); the run stops on SIGTERM with exit 0."""
    log = tmp_path / "run.log"
    proc = subprocess.Popen([*CLI, "run", "--sim", "--profile", "three-axis-1khz",
                             "--duration", "1e9", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60  # a bound on a hang, not a timing assertion
        while (not log.exists() or log.stat().st_size < 200_000) and proc.poll() is None:
            assert time.monotonic() < deadline, "the run never logged its frames"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        # the child's own high-water mark (VmHWM starts afresh at exec; ru_maxrss would
        # count the forked test process), read until it exits
        peak_kb = 0
        while proc.poll() is None:
            peak_kb = max(peak_kb, _vm_hwm_kb(proc.pid))
            time.sleep(0.01)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "SIGTERM: fading out" in err
    assert 0 < peak_kb < 200 * 1024, peak_kb


def _vm_hwm_kb(pid: int) -> int:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    found = re.search(r"^VmHWM:\s+(\d+) kB", status, re.MULTILINE)
    return int(found.group(1)) if found else 0


def test_a_run_longer_than_the_trace_window_gives_the_window_s_figures() -> None:
    """The summary of a long run is that of its first TRACE_WINDOW_S, exactly."""
    profile = load_profile("dms-pitch")

    def figures(duration_s: float) -> dict[str, object]:
        out = asyncio.run(run(profile, RunOptions(sim=True, simulated_clock=True,
                                                  duration_s=duration_s, pilot="step:20"),
                              say=lambda t: None))
        return {k: v for k, v in out["axes"]["pitch"].items() if k != "phase"}

    window = figures(TRACE_WINDOW_S)
    longer = figures(TRACE_WINDOW_S + 30.0)
    assert window == longer
    assert window["overshoot"] == pytest.approx(1.07, abs=0.01)  # the README's dms-pitch


# --------------------------------------------------------------------------- truncation

@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("edges-logs")
    logs = {}
    for suffix in (".blf", ".asc", ".trc", ".log", ".csv", ".log.gz", ".asc.gz"):
        path = folder / f"run{suffix}"
        asyncio.run(run(load_profile("dms-pitch"), RunOptions(
            sim=True, simulated_clock=True, duration_s=2.0, log_path=path),
            say=lambda t: None))
        logs[suffix] = path
    return logs


def _monitor_json(capsys: pytest.CaptureFixture[str], path: Path,
                  *gates: str) -> tuple[int, dict]:
    """``loader-rt monitor PATH --json [--fail-on GATES]`` in this process (its CLI in a
    process of its own: tests/test_monitor_cli.py)."""
    return monitor_json(capsys, path, *(["--fail-on", ",".join(gates)] if gates else []))


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".trc", ".log", ".csv", ".log.gz",
                                    ".asc.gz"])
def test_half_a_log_is_truncated_gated_and_analysed_up_to_the_cut(
        sim_logs: dict[str, Path], tmp_path: Path, suffix: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    whole = sim_logs[suffix]
    code, full = _monitor_json(capsys, whole, "truncated", "late", "missed", "e2e", "stopped",
                               "absent", "errors")
    assert code == 0 and full["truncated"] is None
    half = tmp_path / f"half{suffix}"
    data = whole.read_bytes()
    half.write_bytes(data[:len(data) // 2])
    code, cut = _monitor_json(capsys, half, "truncated")
    assert code == 1
    verdict = cut["truncated"]["verdict"]
    assert re.match(r"truncated at \d+\.\d+ s into the log \(byte \d+\): ", verdict), verdict
    # everything before the cut analysed: every frame of the whole log up to the last
    # one read back from the half
    frames = cut["all_channels"]["frames"]
    stamps = [m.timestamp for m in read_log(whole)]
    assert 0.3 * len(stamps) < frames < len(stamps)
    at_s = cut["truncated"]["at_s"]  # (frames of one instant may straddle the cut)
    assert sum(t < at_s - 1e-6 for t in stamps) < frames <= sum(t <= at_s + 1e-6 for t in stamps)
    # other gates still judge the part before the cut
    code, _ = _monitor_json(capsys, half, "late", "e2e", "errors")
    assert code == 0


def test_a_blf_never_closed_and_an_asc_without_end_block_are_truncated(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blf, asc = tmp_path / "killed.blf", tmp_path / "killed.asc"
    for path in (blf, asc):
        w = open_log_writer(path)
        for i in range(50):
            w.write(0x100, bytes(8), 1.0 + i * 0.001, is_rx=True)
        w.flush()  # on disk; then the writer "dies" without closing
        w._writer.file.close()
    _, report = _monitor_json(capsys, blf)
    assert "never closed" in report["truncated"]["reason"]
    assert report["all_channels"]["frames"] == 50
    _, report = _monitor_json(capsys, asc)
    assert "End TriggerBlock" in report["truncated"]["reason"]
    assert report["all_channels"]["frames"] == 50


# --------------------------------------------------------------------------- monitor figures

def test_regular_loader_state_stream_shows_no_jitter(
        sim_logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """dms-pitch: LoaderState at T/8 = 3.906 ms (256 Hz), judged against T; its jitter
    is measured from its own period, not from its 1 ms DBC cycle (was 2.9 ms)."""
    _, report = _monitor_json(capsys, sim_logs[".blf"])
    state = one_channel(report)["messages"]["LoaderState_Pitch"]
    assert state["period_ms"]["p99"] == pytest.approx(1000 / 256, abs=2e-3)
    assert state["jitter_ms"]["max"] <= 0.002  # the format's timestamp resolution


def test_report_is_per_channel_with_an_all_channel_total() -> None:
    analyzer = Analyzer(Codec())
    for i in range(20):
        analyzer.feed(0x100, bytes(8), i * 0.001, channel="a")  # bad CRC: e2e events
    analyzer.finish()
    report = analyzer.report()
    assert set(report["channels"]) == {"a"}
    assert report["events"] and all(e["channel"] == "a" for e in report["events"])
    analyzer.feed(0x100, bytes(8), 0.03, channel="b")
    report = analyzer.report()
    assert report["all_channels"]["frames"] == 21 and report["all_channels"]["channels"] == 2
    assert report["all_channels"]["totals"]["e2e"] == sum(
        ch["totals"]["e2e"] for ch in report["channels"].values())
    assert not {"messages", "bus_load_percent", "loop_latency_ms"} & set(report)


def test_bus_load_of_a_few_frames_is_flagged(
        sim_logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    analyzer = Analyzer(Codec())
    for i in range(4):
        analyzer.feed(0x100, bytes(8), i * 0.004)
    assert one_channel(analyzer.report())["bus_load_low_sample"] is True
    _, report = _monitor_json(capsys, sim_logs[".blf"])
    assert one_channel(report)["bus_load_low_sample"] is False


def test_can_fd_frame_on_a_classic_dbc_id_is_named_so() -> None:
    codec = Codec()
    arb_id, data = codec.encode(LoaderState(
        axis=Axis.PITCH, position_m=0.0, velocity_m_per_s=0.0, force_n=0.0, engaged=False,
        mode=CommandMode.LEGACY, fault=False, watchdog_latched=False))
    analyzer = Analyzer(codec)
    verdict = analyzer.feed(arb_id, data, 0.0, is_fd=True)
    assert verdict.kind == "fd_on_classic"
    msg = one_channel(analyzer.report())["messages"]["LoaderState_Pitch"]
    assert msg["rejected"] == {"fd_on_classic": 1} and msg["e2e_errors"] == 1
    assert analyzer.report()["events"][-1]["detail"] == \
        "a CAN FD frame on a classic CAN message of the DBC"


# --------------------------------------------------------------------------- conventions

def test_simulated_logs_carry_a_stable_interface_name_and_a_real_date(
        sim_logs: dict[str, Path]) -> None:
    assert len(SIM_LOG_CHANNEL) <= 15 and re.fullmatch(r"[a-z][a-z0-9]*", SIM_LOG_CHANNEL)
    lines = sim_logs[".log"].read_text().splitlines()
    assert all(line.split()[1] == SIM_LOG_CHANNEL for line in lines)
    assert float(lines[0].split()[0].strip("()")) > 1.7e9  # after 2023, not 1970
    asc = sim_logs[".asc"].read_text()
    begin = re.search(r"Begin Triggerblock \w+ \w+ +\d+ [\d:.]+ (\d{4})", asc)
    assert begin is not None and int(begin.group(1)) >= 2024


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils (log2asc) not installed")
def test_can_utils_parses_every_line_of_a_simulated_log(sim_logs: dict[str, Path],
                                                        tmp_path: Path) -> None:
    """canplayer needs a SocketCAN interface (none here); log2asc reads the same candump
    format with can-utils' own parser (lib.c parse_canframe): every frame converts."""
    out = tmp_path / "replay.asc"
    proc = subprocess.run(["log2asc", "-I", str(sim_logs[".log"]), "-O", str(out),
                           SIM_LOG_CHANNEL], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    frames = [line for line in out.read_text().splitlines() if re.match(r"\s+\d+\.\d+ 1 ", line)]
    assert len(frames) == len(sim_logs[".log"].read_text().splitlines())
