"""The monitor on the daemon's own log (simulated clock): exact periods, nothing flagged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from monitor_report import one_channel

from loader_rt.cli import main
from loader_rt.codec import Contract
from loader_rt.config import load_profile
from loader_rt.rates import configured_budget


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_monitor_on_a_simulated_daemon_log(tmp_path: Path, suffix: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / f"run{suffix}"
    assert main(["run", "--sim", "--profile", "three-axis-1khz", "--duration", "0.5",
                 "--log", str(log), "--json"]) == 0
    capsys.readouterr()
    assert main(["monitor", str(log), "--json", "--fail-on", "late,missed,e2e,stopped"]) == 0
    report = json.loads(capsys.readouterr().out)
    msgs = one_channel(report)["messages"]
    # the bus budget of the profile: LoaderState every loader.state_period_s (4 ms),
    # GradientCmd on change, at most every 4 ms, at least every 20 ms
    for axis in ("Pitch", "Roll", "Yaw"):
        m = msgs[f"LoaderState_{axis}"]
        assert m["period_ms"]["p50"] == pytest.approx(4.0, abs=2e-3)
        assert m["period_ms"]["max"] == pytest.approx(4.0, abs=2e-3)
        g = msgs[f"GradientCmd_{axis}"]
        assert g["period_ms"]["min"] >= 4.0 - 2e-3
        assert g["period_ms"]["max"] <= 20.0 + 2e-3
        for m in (msgs[f"LoaderState_{axis}"], g):
            assert (m["late"], m["missed"], m["e2e_errors"]) == (0, 0, 0)
    assert {k: report["all_channels"]["totals"][k] for k in ("late", "missed", "e2e", "stopped", "absent")} == \
        {"late": 0, "missed": 0, "e2e": 0, "stopped": 0, "absent": 0}
    # the latched output: a command answers the newest state at least one T later,
    # and (states every 4 ms, commands on change) at most one state period later
    assert 1.0 - 2e-3 <= one_channel(report)["loop_latency_ms"]["p50"] <= 4.0 + 2e-3
    # the measured load stays inside the configured budget (86 % before the budget)
    budget = configured_budget(load_profile("three-axis-1khz"), Contract())
    assert 10 < one_channel(report)["bus_load_percent_worst"] <= 100 * budget.worst
    assert one_channel(report)["bus_load_percent_unstuffed"] <= 100 * budget.typical
