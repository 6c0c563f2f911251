"""``loader-rt monitor`` from the command line: JSON shape, gating, pipes, errors, plot, view."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from monitor_report import one_channel
from test_monitor_traffic import clean_traffic, write_log

from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.monitor.analyzer import Analyzer, Frame
from loader_rt.monitor.view import plain_line, render_text, sparkline


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("monitor-logs")
    frames = clean_traffic(0.3)
    state_pitch = next(m.frame_id for m in Codec().messages() if m.name == "LoaderState_Pitch")
    hits = [i for i, f in enumerate(frames) if f.arbitration_id == state_pitch]
    lossy = [f for i, f in enumerate(frames) if i != hits[100]]
    return {
        "clean": write_log(frames, root / "clean.blf"),
        "lossy": write_log(lossy, root / "lossy.asc"),
    }


LEAKS_READER = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["monitor", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_json_shape(capsys: pytest.CaptureFixture[str], logs: dict[str, Path]) -> None:
    code, out, _ = run(capsys, str(logs["clean"]), "--json")
    assert code == 0
    report = json.loads(out)
    assert set(report) == {"bitrate", "late_tolerance", "stop_cycles", "channels",
                           "all_channels", "silent", "truncated", "events"}
    for key in ("duration_s", "bus_load_percent", "messages", "loop_latency_ms", "feel_timing"):
        assert key in one_channel(report)
    assert set(report["all_channels"]["totals"]) >= {"late", "missed", "truncated"}
    msg = one_channel(report)["messages"]["LoaderState_Pitch"]
    for key in ("count", "rate_hz", "period_ms", "late", "missed", "e2e_errors"):
        assert key in msg
    assert set(msg["period_ms"]) >= {"p50", "p99", "max"}
    assert msg["count"] == 300 and msg["period_ms"]["p99"] == pytest.approx(1.0, abs=2e-3)
    # first frame LoaderState at 0, last LoaderState at 299 ms (GradientCmd, every
    # 20 ms, last at 280.3 ms)
    assert report["all_channels"]["duration_s"] == pytest.approx(0.299, abs=1e-5)
    assert one_channel(report)["loop_latency_ms"]["p99"] == pytest.approx(0.3, abs=2e-3)


@pytest.mark.parametrize(
    ("log", "gates", "expected"),
    [("clean", "late,missed,e2e,stopped,absent,errors", 0), ("lossy", "", 0),
     ("lossy", "late", 0), ("lossy", "missed", 1), ("lossy", "e2e", 0),
     ("lossy", "late,missed,e2e", 1)],
    ids=["clean-all-gates", "lossy-no-gate", "lossy-late", "lossy-missed", "lossy-e2e",
         "lossy-all"],
)
def test_fail_on_exit_codes(capsys: pytest.CaptureFixture[str], logs: dict[str, Path],
                            log: str, gates: str, expected: int) -> None:
    code, out, err = run(capsys, str(logs[log]), "--json", "--fail-on", gates)
    assert code == expected
    report = json.loads(out)
    totals = {k: report["all_channels"]["totals"][k] for k in ("late", "lost", "missed", "e2e", "stopped")}
    # one deleted state frame: the alive counter shows it lost; the next frame is on
    # time (not late) and usable (OKSOMELOST, not an E2E error)
    assert totals == ({"late": 0, "lost": 0, "missed": 0, "e2e": 0, "stopped": 0}
                      if log == "clean" else
                      {"late": 0, "lost": 1, "missed": 1, "e2e": 0, "stopped": 0})
    if expected:
        assert "gated condition occurred: missed" in err


def test_interval_json_lines(capsys: pytest.CaptureFixture[str], logs: dict[str, Path]) -> None:
    code, out, _ = run(capsys, str(logs["clean"]), "--json", "--interval", "0.1")
    assert code == 0
    lines = [json.loads(line) for line in out.splitlines()]
    # 0.3 s of log time in 0.1 s intervals (start, start + 0.1]: lines at 0.1, 0.2 and
    # the end of the file (the last, once, marked final); a frame on a boundary closes
    # its interval (states at 0, 1 ... 100 ms: 101 in the first)
    assert [r["interval"] for r in lines] == [0, 1, 2]
    assert [r["final"] for r in lines] == [False, False, True]
    counts = [one_channel(r)["messages"]["LoaderState_Pitch"]["count"] for r in lines]
    assert counts == [101, 201, 300]


def test_plain_pipe_has_no_control_codes(capsys: pytest.CaptureFixture[str],
                                         logs: dict[str, Path]) -> None:
    code, out, _ = run(capsys, str(logs["lossy"]), "--interval", "0.1")
    assert code == 0
    assert "\x1b" not in out
    assert out.splitlines()[0].startswith("t=")
    assert "LoaderState_Pitch" in out and "lost=1" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [(["/nonexistent/x.blf"], "no such file"),
     (["{tmp}/x.xyz"], "unknown log format"),
     # loader_rt.bus.read_log does not close python-can's reader when parsing fails
     # (reported to the lead): the leaked file's ResourceWarning is not this test's subject
     pytest.param(["{tmp}/garbage.csv"], "cannot parse log", marks=LEAKS_READER),
     pytest.param(["{tmp}/garbage.blf"], "cannot parse log", marks=LEAKS_READER),
     (["{tmp}/empty.log"], "holds no CAN frames"),
     (["--dbc", "/nonexistent.dbc", "{clean}"], "cannot read DBC"),
     (["--dbc", "{tmp}/garbage.dbc", "{clean}"], "cannot load DBC"),
     (["--fail-on", "late,slow", "{clean}"], "unknown condition 'slow'"),
     (["-i", "socketcan", "-c", "nosuchcan9", "--once", "--duration", "0.1"],
      "cannot open CAN bus")],
    ids=["missing-log", "unknown-format", "corrupt-csv", "corrupt-blf", "empty-log", "missing-dbc", "garbage-dbc",
         "bad-gate", "bus-cannot-open"],
)
def test_errors_are_one_line_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    logs: dict[str, Path], argv: list[str],
                                    message: str) -> None:
    (tmp_path / "x.xyz").write_text("hello")
    (tmp_path / "garbage.blf").write_bytes(b"NOT A BLF FILE" + bytes(range(256)) * 4)
    (tmp_path / "empty.log").write_text("")
    (tmp_path / "garbage.csv").write_text("timestamp,arbitration_id,extended,remote,error,"
                                          "dlc,data\n1.0,zz,0,0,0,8,AAAA\n")
    (tmp_path / "garbage.dbc").write_text("BO_ this is not a dbc {{{\n")
    argv = [a.format(tmp=tmp_path, clean=logs["clean"]) for a in argv]
    code, _, err = run(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("loader-rt monitor: error:") and message in lines[0]


def test_plot_writes_a_png(capsys: pytest.CaptureFixture[str], logs: dict[str, Path],
                           tmp_path: Path) -> None:
    png = tmp_path / "timing.png"
    code, _, _ = run(capsys, str(logs["lossy"]), "--once", "--plot", str(png))
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


# --------------------------------------------------------------------------- view

def _analyzer(frames: list[Frame]) -> Analyzer:
    analyzer = Analyzer(Codec())
    analyzer.feed_all(frames)
    analyzer.finish()
    return analyzer


def test_rich_view_shows_the_key_figures() -> None:
    frames = clean_traffic(0.2)
    text = render_text(_analyzer(frames), width=160)
    assert "\x1b" not in text
    row = next(line for line in text.splitlines() if line.strip().startswith("LoaderState_Pitch"))
    cells = row.split()
    # message, expected (ms, from), count, rate, p50, p99, max, jitter p99, late, lost,
    # missed~ (none: the counter measures loss), stopped, e2e
    assert cells == ["LoaderState_Pitch", "1", "dbc", "200", "1000.0", "1.000", "1.000",
                     "1.000", "0.000", "0", "0", "-", "0", "0"]
    assert "bus load" in text and "loop latency pitch" in text and "feel computer" in text
    # gradient-mode traffic: the legacy frames are not expected, so not "never seen"
    assert "ForceCmd_Pitch" not in text and "never seen" not in text


def test_rich_view_marks_a_bad_message_red() -> None:
    frames = clean_traffic(0.2)
    state_pitch = next(m.frame_id for m in Codec().messages() if m.name == "LoaderState_Pitch")
    hits = [i for i, f in enumerate(frames) if f.arbitration_id == state_pitch]
    lossy = [f for i, f in enumerate(frames) if i not in hits[50:52]]
    text = render_text(_analyzer(lossy), width=160, color=True)
    red_lines = [line for line in text.splitlines() if "\x1b[1;31m" in line]
    assert any("LoaderState_Pitch" in line for line in red_lines)
    assert not any("LoaderState_Roll" in line for line in red_lines)
    row = next(line for line in render_text(_analyzer(lossy), width=160).splitlines()
               if line.strip().startswith("LoaderState_Pitch"))
    # two states deleted: lost 2 (counter 3 ahead: P01 OKSOMELOST, usable), the next
    # frame on time (not late), 3 cycles of silence is not yet a stop
    assert row.split()[-5:] == ["0", "2", "-", "0", "0"]  # late, lost, missed~, stopped, e2e


def test_plain_line_and_sparkline() -> None:
    line = plain_line(_analyzer(clean_traffic(0.1)))
    assert line.split()[:2] == ["t=0.10s", "frames=370"]  # 3x100 + 3x5 + 3x10 + 3x5 + 10
    assert "late=0 lost=0 missed_est=0 stopped=0 e2e=0 errors=0 rtr=0" in line
    assert sparkline([0, 1, 4, 8]) == " ▁▄█"
    assert sparkline([0, 0]) == "  "


def test_plot_without_matplotlib_is_a_one_line_error(
        capsys: pytest.CaptureFixture[str], logs: dict[str, Path], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    code, _, err = run(capsys, str(logs["clean"]), "--plot", str(tmp_path / "x.png"))
    assert code == 2
    assert err.strip() == ("loader-rt monitor: error: --plot needs matplotlib: "
                           "pip install 'loader-rt[plots]'")
    assert not (tmp_path / "x.png").exists()
