"""The daemon's closed loop over a real virtual CAN bus on the simulated clock,
checked against the brief's Table I and the analysis toolkit."""

from __future__ import annotations

import asyncio
import itertools
import json
from pathlib import Path
from typing import Any

import pytest

from loader_rt.analysis import Loop, sampled_stick_mode, step_response
from loader_rt.analysis import estimate as estimate_step
from loader_rt.bus import read_log
from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.config import load_profile
from loader_rt.errors import StabilityError
from loader_rt.messages import Axis, CommandMode, ForceCommand, LoaderState
from loader_rt.runtime.daemon import RunOptions, run

M, K = 1.042, 1751.26


def _sim(profile_name: str = "dms-pitch", *, pilot: str = "step:20", duration: float = 3.0,
         log: Path | None = None, **axis: Any) -> dict[str, Any]:
    profile = load_profile(profile_name)
    mode = axis.pop("mode", None)
    period = axis.pop("period", None)
    if mode is not None:
        profile = profile.replace(mode=mode)
    if period is not None:
        profile = profile.replace(period_s=period)
    if axis:
        profile = profile.replace_axes(**axis)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=duration, pilot=pilot,
                         log_path=log)
    return asyncio.run(run(profile, options, say=lambda text: None))


# Table I, case I: (b, T, recursive overshoot)
TABLE_I = [
    (68.445, 1 / 32, 1.90),
    (85.520, 1 / 32, 1.63),
    (119.669, 1 / 32, 1.29),
    (171.040, 1 / 32, 1.07),
    (205.189, 1 / 32, 1.01),
    (119.669, 1 / 16, 1.99),
    (171.040, 1 / 16, 1.52),
    (205.189, 1 / 16, 1.33),
]


@pytest.mark.parametrize(("b", "period", "table"), TABLE_I,
                         ids=[f"b{b:g}-T1/{round(1 / t)}" for b, t, _ in TABLE_I])
def test_legacy_overshoot_matches_table_i_and_the_recursion(b: float, period: float,
                                                            table: float) -> None:
    summary = _sim(hardware_damping_n_s_per_m=b, period=period, duration=4.0)
    pitch = summary["axes"]["pitch"]
    assert summary["mode"] == "legacy" and summary["rx_errors"] == {}
    assert summary["missed"] == 0 and summary["overruns"] == 0
    assert pitch["overshoot"] == pytest.approx(table, abs=0.02)
    rec = estimate_step(step_response(Loop(M, b, K, period), 400))
    assert pitch["overshoot"] == pytest.approx(float(rec.overshoot), abs=0.005)


def test_legacy_frequency_error_matches_the_closed_loop_poles() -> None:
    pitch = _sim()["axes"]["pitch"]
    mode = sampled_stick_mode(Loop(M, 171.04, K, 1 / 32))
    assert pitch["omega_n"] == pytest.approx(float(mode.omega_n_rad_per_s), rel=0.01)
    assert pitch["zeta"] == pytest.approx(float(mode.zeta), abs=0.01)
    assert pitch["frequency_ratio"] < 0.6  # the paper's finding: far below omega_c


def test_async_step_matches_case_ii_of_the_recursion() -> None:
    pitch = _sim(pilot="step:20@async")["axes"]["pitch"]
    rec = estimate_step(step_response(Loop(M, 171.04, K, 1 / 32), 400, case="async"))
    assert pitch["case"] == "async"
    assert pitch["overshoot"] == pytest.approx(float(rec.overshoot), abs=0.01)


def test_gradient_mode_keeps_the_continuous_frequency_and_damping() -> None:
    """Brief section 6: with K and b sent instead of K x, the loop keeps
    omega_c and the target zeta, where legacy mode loses half its frequency."""
    gradient = _sim(mode=CommandMode.GRADIENT, hardware_damping_n_s_per_m=10.0)
    pitch = gradient["axes"]["pitch"]
    assert gradient["mode"] == "gradient"
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.01)
    assert pitch["zeta"] == pytest.approx(0.7, abs=0.03)
    legacy = _sim(hardware_damping_n_s_per_m=180.7)["axes"]["pitch"]  # zeta 0.7 in legacy
    assert legacy["frequency_ratio"] < 0.6


def test_unstable_legacy_configuration_is_refused_before_engaging() -> None:
    with pytest.raises(StabilityError, match=r"62\.\d N s/m.*180\.\d N s/m for zeta = 0.7"):
        _sim(hardware_damping_n_s_per_m=59.835)


def test_cli_refuses_unstable_with_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--sim", "--damping", "59.835"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "UNSTABLE" in err and "--allow-unstable" in err


def test_cli_json_summary_shape(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--sim", "--clock", "simulated", "--duration", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("mode", "period", "frames", "overruns", "missed", "wake_latency_us", "axes"):
        assert key in out
    assert set(out["wake_latency_us"]) >= {"p50", "p99", "max"}
    assert set(out["axes"]["pitch"]) >= {"overshoot", "omega_n", "zeta", "omega_c"}
    assert out["frames"] == 80  # 2 s at T = 1/32 s, then the 0.5 s fade-out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [(["run", "--sim", "--period", "0"], "--period"),
     (["run", "--sim", "--profile", "nope"], "unknown profile"),
     (["run", "--clock", "simulated"], "--sim"),
     (["run", "--sim", "--input", "wobble:3"], "wobble")],
    ids=["zero-period", "unknown-profile", "sim-clock-needs-sim", "bad-input"],
)
def test_cli_bad_input_one_line_exit_2(argv: list[str], needle: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_log_records_every_frame_on_the_simulated_time_base(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    _sim(duration=1.5, log=path)
    codec = Codec()
    state_id = codec.frame_id(LoaderState, Axis.PITCH)
    force_id = codec.frame_id(ForceCommand, Axis.PITCH)
    frames = list(read_log(path))
    states = [f.timestamp for f in frames if f.arbitration_id == state_id]
    forces = [f.timestamp for f in frames if f.arbitration_id == force_id]
    assert len(states) > 40 and len(forces) > 40
    # one state per state period (default: per frame T = 1/32 s, but at most 5 ms
    # apart: T / 8 = 1/256 s; the loader integrates at 1/1024 s and reports every 4th
    # sample), so one on every frame instant; to the format's timestamp resolution, 1 us
    gaps = [b - a for a, b in itertools.pairwise(states)]
    assert max(abs(g - 1 / 256) for g in gaps) < 2e-6
    t0 = states[0]  # the formats' time origin differs (absolute, relative)
    assert all(abs((t - t0) * 256 - round((t - t0) * 256)) < 1e-3 for t in states)
    assert {round((t - t0) * 32) for t in forces} <= {round((t - t0) * 32) for t in states}
    fgaps = [b - a for a, b in itertools.pairwise(forces)]
    assert max(abs(g - 1 / 32) for g in fgaps) < 2e-6
    for f in frames:  # real frames: the DBC's length, an intact E2E CRC
        check = codec.inspect(f.arbitration_id, bytes(f.data))
        assert check.length_ok, f
        assert check.crc_ok is True, f  # every message of the DBC carries E2E P01
