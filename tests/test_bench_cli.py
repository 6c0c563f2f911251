"""The bench CLI's arguments are bounded (one-line errors, exit 2), ``bench sim``
and ``bench frame`` report both buses, and a command imports only what it needs.
No timing is asserted here: the benchmarks print ratios, the README holds them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from loader_rt.cli import main


@pytest.mark.parametrize(("argv", "needle"), [
    (["bench", "scheduler", "--seconds", "1e308"], "--seconds must be in (0, 3600]"),
    (["bench", "scheduler", "--rate", "0.5", "--seconds", "0.2"], "0.1 frames"),
    (["bench", "scheduler", "--rate", "1e9"], "--rate must be in"),
    (["bench", "sim", "--rounds", "0"], "--rounds"),
    (["bench", "sim", "--profile", "nope"], "unknown profile"),
    (["bench", "frame", "--frames", "0"], "--frames"),
], ids=["huge-seconds", "too-few-frames", "huge-rate", "zero-rounds", "bad-profile",
        "zero-frames"])
def test_bench_bad_arguments_are_one_line_errors(argv: list[str], needle: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_bench_sim_reports_both_buses(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--profile", "dms-pitch", "--seconds", "0.5", "--rounds", "1",
                 "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["profiles"]["dms-pitch"]
    assert row["simulated_s"] == pytest.approx(1.0)  # 0.5 s + the 0.5 s fade-out
    for bus in ("loader-rt-inproc", "virtual"):
        assert row[bus]["x_real_time"] > 0 and row[bus]["us_per_loader_sample"] > 0
    assert row["inproc_over_virtual"] == pytest.approx(
        row["loader-rt-inproc"]["x_real_time"] / row["virtual"]["x_real_time"], rel=0.01)


def test_bench_frame_reports_both_buses(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "frame", "--axes", "1", "--frames", "50", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["frames"] == 50 and r["rx_errors"] == {} and r["virtual"]["rx_errors"] == {}
    assert r["frame_us"]["p50"] > 0 and r["virtual"]["frame_us"]["p50"] > 0


def test_run_sim_imports_neither_the_monitor_view_nor_plotting() -> None:
    code = ("import sys\n"
            "from loader_rt.cli import main\n"
            "assert main(['run', '--sim', '--duration', '0.5']) == 0\n"
            "heavy = {'rich', 'matplotlib', 'scipy', 'control'}\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy"
            " or m.startswith(('loader_rt.monitor', 'loader_rt.cli.analyze'))))\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=120).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_top_level_help_needs_no_subcommand_module() -> None:
    """``loader-rt --help`` (and no or an unknown command) lists the subcommands from
    the static summaries: no subcommand module, no numpy, python-can or cantools."""
    code = ("import sys\n"
            "from loader_rt.cli import main\n"
            "codes = [main(['--help']), main([]), main(['nonsense'])]\n"
            "print(codes)\n"
            "print(sorted(m for m in sys.modules if m.startswith('loader_rt.cli.')"
            " or m.split('.')[0] in {'numpy', 'can', 'cantools'}))\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=120).stdout
    assert out.strip().splitlines()[-2:] == ["[0, 2, 2]", "[]"]


def test_top_level_help_is_the_full_parsers_help() -> None:
    """The static summaries are what every subcommand's own parser says."""
    from loader_rt.cli import build_parser

    assert build_parser(["--help"]).format_help() == build_parser().format_help()
