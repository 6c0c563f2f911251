"""The monitor on the daemon's own log (simulated clock): exact periods, nothing flagged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from loader_rt.cli import main


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_monitor_on_a_simulated_daemon_log(tmp_path: Path, suffix: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / f"run{suffix}"
    assert main(["run", "--sim", "--profile", "three-axis-1khz", "--duration", "0.5",
                 "--log", str(log), "--json"]) == 0
    capsys.readouterr()
    assert main(["monitor", str(log), "--json", "--fail-on", "late,missed,e2e,stopped"]) == 0
    report = json.loads(capsys.readouterr().out)
    msgs = report["messages"]
    for axis in ("Pitch", "Roll", "Yaw"):
        for name in (f"LoaderState_{axis}", f"GradientCmd_{axis}"):
            m = msgs[name]
            assert m["period_ms"]["p50"] == pytest.approx(1.0, abs=2e-3)
            assert m["period_ms"]["max"] == pytest.approx(1.0, abs=2e-3)
            assert (m["late"], m["missed"], m["e2e_errors"]) == (0, 0, 0)
    assert {k: report["totals"][k] for k in ("late", "missed", "e2e", "stopped", "absent")} == \
        {"late": 0, "missed": 0, "e2e": 0, "stopped": 0, "absent": 0}
    # the latched output: a command answers the state of the previous frame, one T later
    assert report["loop_latency_ms"]["p50"] == pytest.approx(1.0, abs=2e-3)
    assert 60 < report["bus_load_percent"] < 90
