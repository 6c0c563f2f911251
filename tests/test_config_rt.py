"""Real-time and log options of ``loader-rt run``: checked before anything starts."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from loader_rt.cli import main as cli_main
from loader_rt.errors import ConfigError
from loader_rt.runtime import rt


@pytest.mark.parametrize(("argv", "match"), [
    (["--timer-slack-ns", "-1"], "--timer-slack-ns"),
    (["--timer-slack-ns", "0"], "--timer-slack-ns"),
    (["--timer-slack-ns", "1000000001"], "--timer-slack-ns"),
    (["--spin-us", "1e12"], "--spin-us"),
    (["--spin-us", "15626"], "--spin-us"),  # dms-pitch: T = 31.25 ms, half is 15625 us
    (["--period", "0.001", "--spin-us", "501"], "--spin-us"),
    (["--fifo", "0"], "--fifo"),
    (["--fifo", "100"], "--fifo"),
    (["--fifo", "50", "--spin-us", "10"], "--spin-us with --fifo"),
    (["--cpus", "0,0"], "named twice"),
    (["--cpus", "4096"], "may use CPUs"),
    (["--cpus", "a"], "comma-separated"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_bad_rt_option_is_one_line_exit_2(argv: list[str], match: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    code = cli_main(["run", "--sim", "--duration", "0.1", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and match in err


def test_spin_at_half_the_period_is_accepted() -> None:
    assert rt.check_spin(15625e-6, 1 / 32) == 15625e-6
    with pytest.raises(ConfigError):
        rt.check_spin(float("nan"), 1 / 32)


def test_rt_check_refuses_non_integers_from_python() -> None:
    with pytest.raises(ConfigError, match="--fifo"):
        rt.check(rt.RtOptions(fifo_priority=True))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="--timer-slack-ns"):
        rt.check(rt.RtOptions(timer_slack_ns=1.5))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="--cpus"):
        rt.check(rt.RtOptions(cpus=()))
    ok = rt.RtOptions(fifo_priority=80, timer_slack_ns=1, cpus=(0,))
    assert rt.check(ok) is ok


def test_apply_checks_before_touching_the_process() -> None:
    with pytest.raises(ConfigError):
        rt.apply(rt.RtOptions(timer_slack_ns=-1))


def test_spin_1e12_with_sim_is_one_line_across_processes() -> None:
    """The issue's case: an ExceptionGroup traceback from the TaskGroup before."""
    proc = subprocess.run(
        [sys.executable, "-m", "loader_rt", "run", "--sim", "--spin-us", "1e12"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--spin-us" in proc.stderr
    assert "Traceback" not in proc.stderr and "ExceptionGroup" not in proc.stderr


@pytest.mark.parametrize(("name", "prepare", "match"), [
    ("old.blf", True, "exists"),
    ("run.mf4", False, "asammdf"),
    ("run.txt", False, "unknown log format"),
    ("missing/run.blf", False, "no such directory"),
], ids=["exists", "mf4", "txt", "nodir"])
def test_bad_log_is_refused_before_the_run(tmp_path: Path, name: str, prepare: bool,
                                           match: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    if name.endswith(".mf4") and importlib.util.find_spec("asammdf") is not None:
        pytest.skip("asammdf installed: .mf4 can be read back")
    path = tmp_path / name
    if prepare:
        path.write_bytes(b"keep me")
    code = cli_main(["run", "--sim", "--duration", "0.1", "--log", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and match in err
    if prepare:
        assert path.read_bytes() == b"keep me"
