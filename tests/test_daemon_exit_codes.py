"""Exit codes that mean what they say (issue 22), each from a real process: a run that
never engaged is exit 5 with its own outcome; a bus is opened only when ``-i`` (or a
``--config`` whose ``[bus]`` names the interface) says which; ``--log-failure continue``
with a log that failed is exit 6 (a real write failure: the file-size limit, EFBIG)."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import uuid
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from loader_rt.cli.run import EXIT_CODES, exit_code

LOADER_RT = [sys.executable, "-m", "loader_rt"]


def _run(*argv: str, preexec: Any = None, timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LOADER_RT, *argv], capture_output=True, text=True,
                          timeout=timeout_s, check=False, preexec_fn=preexec)


@pytest.mark.timeout(60)
def test_a_run_that_never_engaged_is_not_a_success() -> None:
    lonely = f"lonely-{uuid.uuid4().hex}"  # a bus of its own: no loader answers
    done = _run("run", "-i", "virtual", "-c", lonely, "--duration", "2", "--json")
    assert done.returncode == 5, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["outcome"], summary["exit_code"]) == ("never_engaged", 5)
    assert summary["frames"] > 0 and summary["axes"]["pitch"]["phase"] != "running"
    assert "Traceback" not in done.stderr
    assert [line for line in done.stderr.splitlines() if "error" in line] == [
        "loader-rt run: error: never engaged: the loader did not confirm every axis running "
        "before the run ended (no loader answering on this bus, one latched until an "
        "operator re-arm, or a run shorter than the engagement)"]
    # the readable summary says it too
    text = _run("run", "-i", "virtual", "-c", lonely, "--duration", "0.5")
    assert text.returncode == 5 and "outcome never engaged, exit 5" in text.stdout


@pytest.mark.parametrize("command", ["run", "plant"])
def test_a_channel_without_an_interface_is_refused(command: str) -> None:
    done = _run(command, "-c", "lonely", "--duration", "1")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [
        f"loader-rt {command}: error: -c lonely without -i: name the interface too "
        "(e.g. -i socketcan -c lonely, -i virtual -c NAME for an in-process bus)"]


@pytest.mark.timeout(60)
def test_a_config_naming_the_interface_is_an_opt_in_for_the_channel(
        can_remote_server: Any, tmp_path: Path) -> None:
    text = (resources.files("loader_rt.profiles") / "dms-pitch.toml").read_text()
    config = tmp_path / "cockpit.toml"
    config.write_text(text.replace('interface = "virtual"', 'interface = "remote"'))
    done = _run("run", "--config", str(config), "-c", can_remote_server.url,
                "--duration", "0.5", "--json")
    # the bus named by the config's interface and -c opened: nobody answered on it
    assert done.returncode == 5, done.stderr
    assert json.loads(done.stdout)["outcome"] == "never_engaged"


def _file_size_limit(limit_bytes: int) -> Any:
    def limit() -> None:  # in the child: writes past the limit fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return limit


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("policy", "code", "outcome"),
                         [("continue", 6, "completed"), ("stop", 4, "log_failed")])
def test_a_log_that_failed_is_not_a_success(tmp_path: Path, policy: str, code: int,
                                            outcome: str) -> None:
    log = tmp_path / "run.log"
    done = _run("run", "--sim", "--duration", "3", "--log", str(log), "--log-failure",
                policy, "--json", preexec=_file_size_limit(20_000))
    assert done.returncode == code, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["outcome"], summary["exit_code"]) == (outcome, code)
    assert "File too large" in summary["log"]["failed"]
    assert "Traceback" not in done.stderr
    assert log.stat().st_size <= 20_000
    if policy == "continue":  # controlled to the end without the log
        assert summary["axes"]["pitch"]["overshoot"] is not None


def test_every_outcome_has_its_own_code() -> None:
    codes = {exit_code({"outcome": o}) for o in EXIT_CODES if o != "stopped"}
    assert len(codes) == len(EXIT_CODES) - 1 and 1 not in codes  # 1: an unknown outcome
    assert exit_code({"outcome": "completed", "log": {"failed": "disk full"}}) == 6
    assert exit_code({"outcome": "stopped", "log": {"failed": "disk full"}}) == 6
    # a worse outcome keeps its own code when the log failed too
    assert exit_code({"outcome": "never_engaged", "log": {"failed": "disk full"}}) == 5
    assert exit_code({"outcome": "bus_lost", "log": {"failed": "x"}}) == 3
