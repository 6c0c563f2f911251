"""``loader-rt analyze``: JSON contract, human output and error paths."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from loader_rt.cli import main

DMS = ["--mass", "1.042", "--gradient", "1751.26", "--period", "0.03125"]


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def test_step_json_keys_and_values(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "step", *DMS, "--damping", "171.04", "--json"])
    for key in ("stable", "overshoot", "omega_n", "zeta", "omega_c", "omega_n_poles",
                "zeta_poles", "spectral_radius", "continuous_overshoot"):
        assert key in r
    assert r["stable"] is True
    assert r["overshoot"] == pytest.approx(1.07, abs=0.01)  # Table I
    assert r["continuous_overshoot"] == pytest.approx(1.0, abs=1e-3)
    assert r["omega_c"] == pytest.approx(40.99, abs=0.01)
    # the step-response estimate and the poles agree on a well-damped point
    assert r["zeta"] == pytest.approx(r["zeta_poles"], abs=0.02)
    assert r["omega_n"] == pytest.approx(r["omega_n_poles"], rel=0.03)


def test_step_unstable_has_null_overshoot(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "step", *DMS, "--damping", "59.835", "--json"])
    assert r["stable"] is False
    assert r["overshoot"] is None and r["omega_n"] is None and r["zeta"] is None
    assert r["spectral_radius"] > 1.0  # type: ignore[operator]


def test_step_async_and_bob_weight(capsys: pytest.CaptureFixture[str]) -> None:
    r1 = _json(capsys, ["analyze", "step", *DMS, "--damping", "136.89", "--json"])
    r2 = _json(capsys, ["analyze", "step", *DMS, "--damping", "136.89", "--case", "async",
                        "--json"])
    assert r1["stable"] and r2["stable"]
    # same loop: same poles; shorter mean delay -> different (here larger) first peak
    assert r1["zeta_poles"] == pytest.approx(r2["zeta_poles"])
    assert r1["overshoot"] != pytest.approx(r2["overshoot"], abs=1e-4)
    r3 = _json(capsys, ["analyze", "step", *DMS, "--damping", "136.89", "--bob-weight",
                        "48.93", "--gearing", "3.2808", "--actuator-lag", "0.05", "--json"])
    assert r3["omega_c"] == pytest.approx(math.sqrt((1751.26 + 48.93 * 3.2808) / 1.042))


def test_step_us_units_equal_si(capsys: pytest.CaptureFixture[str]) -> None:
    si = _json(capsys, ["analyze", "step", *DMS, "--damping", "171.04", "--json"])
    us = _json(capsys, ["analyze", "step", "--mass", str(1 / 14), "--gradient", "120",
                        "--period", "0.03125", "--damping", "11.72", "--us-units", "--json"])
    assert us["overshoot"] == pytest.approx(si["overshoot"], abs=2e-3)


def test_design_profile_json(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "design", "--profile", "dms-pitch", "--json"])
    for key in ("omega_c", "b_continuous", "b_sampled", "damping_ratio", "omega_n",
                "frequency_ratio", "phase_lag_deg_1hz", "force_error_1hz",
                "stable_min_damping"):
        assert isinstance(r[key], float), key
    assert r["b_continuous"] == pytest.approx(2 * 0.7 * math.sqrt(1751.26 * 1.042))
    assert r["damping_ratio"] == pytest.approx(r["b_sampled"] / r["b_continuous"])  # type: ignore[operator]
    assert r["frequency_ratio"] == pytest.approx(r["omega_n"] / r["omega_c"])  # type: ignore[operator]
    # Table I brackets zeta = 0.7 at T = 1/32: overshoot 1.07 at 171 and 1.03 at 188
    # (a zeta = 0.7 second-order system overshoots 4.6 %)
    assert 171.04 < r["b_sampled"] < 188.114  # type: ignore[operator]
    assert 59.835 < r["stable_min_damping"] < 68.445  # type: ignore[operator]
    assert r["force_error_1hz"] > 0  # type: ignore[operator]


def test_design_flags_override_profile(capsys: pytest.CaptureFixture[str]) -> None:
    base = _json(capsys, ["analyze", "design", "--profile", "dms-pitch", "--json"])
    faster = _json(capsys, ["analyze", "design", "--profile", "dms-pitch", "--period",
                            "0.001", "--json"])
    explicit = _json(capsys, ["analyze", "design", *DMS, "--json"])
    assert explicit["b_sampled"] == pytest.approx(base["b_sampled"], rel=1e-9)
    assert faster["period_s"] == 0.001
    assert faster["damping_ratio"] < base["damping_ratio"]  # type: ignore[operator]
    assert faster["damping_ratio"] == pytest.approx(1.0, abs=0.05)


def test_design_human_output_is_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "design", "--profile", "dms-pitch"]) == 0
    out = capsys.readouterr().out
    assert "b_sampled" in out and "rad/s" in out and "N s/m" in out and "{" not in out
    assert "Fig. 13" in out


def test_step_human_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "step", *DMS, "--damping", "171.04"]) == 0
    out = capsys.readouterr().out
    assert "overshoot" in out and "1.070" in out and "{" not in out


@pytest.mark.parametrize(("argv", "names"), [
    (["analyze", "step", "--mass", "-1", "--damping", "1", "--gradient", "1", "--period", "1"],
     "--mass"),
    (["analyze", "step", "--mass", "1", "--damping", "1", "--gradient", "1", "--period", "0"],
     "--period"),
    (["analyze", "step", "--mass", "x", "--damping", "1", "--gradient", "1", "--period", "1"],
     "--mass"),
    (["analyze", "step", "--mass", "1", "--damping", "1", "--gradient", "0", "--period", "1"],
     "gradient"),
    (["analyze", "step", *DMS, "--damping", "1", "--samples", "0"], "--samples"),
    (["analyze", "design", "--profile", "no-such-profile"], "no-such-profile"),
    (["analyze", "design", "--mass", "1"], "--gradient"),
    (["analyze", "design", *DMS, "--zeta", "-0.7"], "--zeta"),
], ids=["negative-mass", "zero-period", "non-numeric", "zero-stiffness", "samples",
        "unknown-profile", "missing-gradient", "negative-zeta"])
def test_bad_input_is_one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str],
                                      names: str) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse type errors exit from parse_args
        code = int(exc.code or 0)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "\n" not in err and "Traceback" not in err
    assert names in err


def test_charts_print_tables(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "charts"]) == 0
    out = capsys.readouterr().out
    assert "| 68.445 | 1.01 | 1.90 |" in out
    assert "Unstable" in out and "omega_n / omega_c" in out


def test_charts_write_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "charts", "--out", str(tmp_path), "--points", "12"]) == 0
    for stem in ("fig10", "fig11", "fig12", "fig13"):
        assert (tmp_path / f"{stem}.png").stat().st_size > 1000
        lines = (tmp_path / f"{stem}.csv").read_text().splitlines()
        assert len(lines) == 13 and lines[0].startswith("omega_c_T_over_2pi")
    md = (tmp_path / "table1.md").read_text()
    assert "| 171.040 | 1.00 | 1.07 | 1.52 |" in md


def test_design_compensated_json(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "design", "--profile", "f5e-pitch", "--mode", "compensated",
                       "--json"])
    for key in ("gains", "poles", "omega_n", "zeta_poles", "frequency_ratio",
                "phase_lag_deg_1hz", "stiffness_error_1hz", "margins", "law_pole_radius"):
        assert key in r, key
    assert r["frequency_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert r["zeta_poles"] == pytest.approx(0.7, abs=1e-6)
    assert r["hardware_damping_n_s_per_m"] == 136.89  # the profile's loader
    assert all(p["abs"] < 1 for p in r["poles"])  # type: ignore[union-attr]
    assert len(r["poles"]) == 7  # type: ignore[arg-type]  # order 4 + stick + lag


def test_design_compensated_with_a_sample_age(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "design", "--profile", "dms-pitch", "--mode", "compensated",
                       "--sample-delay", "0.0009765625", "--json"])
    assert r["sample_delay_s"] == 0.0009765625 and r["order"] == 5
    assert r["frequency_ratio"] == pytest.approx(1.0, abs=1e-6)


def test_step_compensated_json(capsys: pytest.CaptureFixture[str]) -> None:
    r = _json(capsys, ["analyze", "step", *DMS, "--damping", "119.67", "--mode",
                       "compensated", "--json"])
    assert r["frequency_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert 1.0 < r["overshoot"] < 1.06  # type: ignore[operator]
    assert r["law_pole_radius"] < 1  # type: ignore[operator]


def test_charts_out_existing_is_one_line_unless_forced(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main(["analyze", "charts", "--out", str(afile), "--points", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "not a directory" in err
    assert main(["analyze", "charts", "--out", str(tmp_path), "--points", "3"]) == 0
    capsys.readouterr()
    assert main(["analyze", "charts", "--out", str(tmp_path), "--points", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--force" in err
    assert main(["analyze", "charts", "--out", str(tmp_path), "--points", "3", "--force"]) == 0


@pytest.mark.parametrize("argv", [
    ["analyze", "step", "--mass", "1e-6", "--gradient", "1e9", "--period", "1", "--damping",
     "0", "--mode", "compensated"],
    ["analyze", "design", "--mass", "1e6", "--gradient", "1e-6", "--period", "1e-6", "--mode",
     "compensated"],
    ["analyze", "design", "--mass", "1e-6", "--gradient", "1e9", "--period", "1"],
    ["analyze", "step", "--mass", "1", "--gradient", "1e12", "--period", "0.5", "--damping",
     "1e-3"],
], ids=["nyquist", "too-fast", "legacy-extreme", "legacy-huge-gradient"])
def test_extreme_values_print_no_numpy_warnings(capsys: pytest.CaptureFixture[str],
                                                argv: list[str]) -> None:
    code = main([*argv, "--json"])
    err = capsys.readouterr().err
    assert "RuntimeWarning" not in err and "Traceback" not in err
    assert code in (0, 2)
    if code == 2:
        assert err.count("\n") == 1
