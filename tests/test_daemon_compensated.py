"""Compensated force mode closed over CAN (issue 12): the feel computer streams legacy
ForceCmd frames computed with the compensated law; the virtual loader renders them.

Checked against the analysis toolkit's design (loader_rt.analysis.compensated): the
identified pair (frame-rate ARX of the loop's characteristic order, as the run summary
does) and, more strictly, the frame-by-frame response against the design's own
recursion (within position quanta of the DBC, 10 um).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest

from loader_rt.analysis.compensated import closed_loop_poles, fit_plant, step_response, target_s
from loader_rt.cli import main
from loader_rt.config import Profile, load_profile
from loader_rt.messages import Axis, CommandMode
from loader_rt.runtime import guard
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.testing.faults import Fault, run_in_process

QUANTUM_M = 1e-5


def _run(profile: Profile, pilot: str = "step:20", duration: float = 3.0) -> tuple[Daemon, dict]:
    daemon = Daemon(profile, RunOptions(sim=True, simulated_clock=True, duration_s=duration,
                                        pilot=pilot), say=lambda text: None)
    return daemon, asyncio.run(daemon.run())


def _paper(period_s: float, damping: float) -> Profile:
    return load_profile("dms-pitch").replace(period_s=period_s, compensated=True).replace_axes(
        hardware_damping_n_s_per_m=damping)


@pytest.mark.parametrize(("period_s", "damping", "ratio_min", "tol"), [
    pytest.param(1 / 64, 59.84, 0.95, 0.01, id="wcT/2pi=0.1-b_c"),
    pytest.param(1 / 64, 100.0, 0.95, 0.01, id="wcT/2pi=0.1-1.7b_c"),
    pytest.param(1 / 32, 100.0, 0.90, 0.01, id="T=1/32-1.7b_c"),
])
def test_compensated_keeps_the_continuous_pair(period_s: float, damping: float,
                                               ratio_min: float, tol: float) -> None:
    daemon, summary = _run(_paper(period_s, damping))
    pitch = summary["axes"]["pitch"]
    assert summary["mode"] == "compensated" and summary["rx_errors"] == {}
    assert pitch["frequency_ratio"] >= ratio_min
    assert pitch["zeta"] == pytest.approx(0.7, abs=0.05 if tol < 0.05 else 0.1)
    assert pitch["design_omega_n"] == pytest.approx(40.996, abs=0.01)
    # identified (the law's pair on the plant the response shows: mass and damping
    # fitted through the design's recursion) vs the toolkit's design: 1 %, at T = 1/32
    # too, where the pair decays by |z| = 0.41 a frame (a free ARX fit of the loop's
    # order resolves that only to ~10 % from 10-um samples)
    assert pitch["pair_fit"] == "plant"
    assert pitch["omega_n"] == pytest.approx(pitch["design_omega_n"], rel=tol)
    assert pitch["fitted_mass_kg"] == pytest.approx(pitch["design_mass_kg"], rel=0.01)
    assert pitch["fitted_damping_n_s_per_m"] == pytest.approx(damping, rel=0.01)
    # the strict check: the closed loop over CAN is the designed loop, frame by frame
    rt = daemon.loop.axes[Axis.PITCH]  # type: ignore[union-attr]
    design = daemon.designs[Axis.PITCH]
    t, x = np.array(rt.trace.time_s), np.array(rt.trace.position_m)
    y = x[t >= daemon.step_time_s - 1e-9][:40]  # type: ignore[operator]
    x_static = 20.0 / 1751.26
    ref = step_response(design, y.size) * x_static
    assert np.max(np.abs(y - ref)) <= 2 * QUANTUM_M


def test_compensated_with_bob_weight_and_actuator_lag() -> None:
    f5e = load_profile("f5e-pitch")
    profile = f5e.replace(period_s=1 / 32, compensated=True).replace_axes(
        hardware_damping_n_s_per_m=110.0)
    _, summary = _run(profile)
    pitch = summary["axes"]["pitch"]
    assert pitch["frequency_ratio"] >= 0.90
    assert pitch["omega_n"] == pytest.approx(pitch["design_omega_n"], rel=0.01)
    assert pitch["zeta"] == pytest.approx(pitch["design_zeta"], abs=0.01)
    assert pitch["pair_fit"] == "plant"  # (the bob weight and the lag in the model)
    assert pitch["fitted_mass_kg"] == pytest.approx(pitch["design_mass_kg"], rel=0.01)
    assert pitch["fitted_damping_n_s_per_m"] == pytest.approx(110.0, rel=0.01)
    assert max(pitch["design_poles_abs_z"]) < 0.5
    # legacy at the same damping keeps about half the frequency (the paper's finding)
    _, legacy = _run(dataclasses.replace(profile, compensated=False))
    assert legacy["axes"]["pitch"]["frequency_ratio"] < 0.6


@pytest.mark.parametrize("mass_factor", [0.8, 1.2], ids=["plant-mass-20%-light",
                                                          "plant-mass-20%-heavy"])
def test_compensated_is_robust_to_a_20_percent_mass_error(mass_factor: float) -> None:
    """The virtual loader's stick is 20 % lighter or heavier than the feel computer's
    model. Over CAN the loop is exactly the toolkit's mismatched hybrid loop (frame by
    frame), whose poles are all inside the unit circle with the dominant pair at
    >= 0.9 of the true stick's omega_c."""
    feel = _paper(1 / 32, 110.0)
    m_true = feel.axes[0].mass_kg * mass_factor
    plant = feel.replace_axes(mass_kg=m_true)
    fault = Fault("mismatch", "", lambda run, t: None, lambda run: ("", True),
                  pilot="step:20@1.0", duration_s=2.5, cross_process=False)
    run = run_in_process(fault, feel, plant_profile=plant)
    assert run.loop is not None
    rt = run.loop.axes[Axis.PITCH]
    t, x = np.array(rt.trace.time_s), np.array(rt.trace.position_m)
    y = x[t >= 1.0 - 1e-9][:40]
    des = guard.check_compensated(feel)[0]  # the feel computer's design (nominal mass)
    ref = step_response(des, y.size, mass_kg=m_true) * (20.0 / 1751.26)
    assert np.max(np.abs(y - ref)) <= 2 * QUANTUM_M
    z = closed_loop_poles(des, mass_kg=m_true)
    assert np.max(np.abs(z)) < 1.0
    s_poles = np.log(z[np.abs(z) > 1e-9].astype(complex)) / des.period_s
    pair = s_poles[np.argmin(np.abs(s_poles - target_s(des)))]
    true_omega_c = math.sqrt(plant.axes[0].gradient_n_per_m / m_true)
    assert abs(pair) / true_omega_c >= 0.90
    # the run's own identification finds the stick's true mass, and that pair
    fitted = fit_plant(y / (20.0 / 1751.26), des)
    assert fitted.mass_kg == pytest.approx(m_true, rel=0.01)
    assert fitted.damping_n_s_per_m == pytest.approx(110.0, rel=0.01)
    assert fitted.mode.omega_n_rad_per_s == pytest.approx(abs(pair), rel=0.01)


def test_a_saturated_stick_is_no_plant_and_the_summary_stands() -> None:
    """400 N into the stick: it reaches its end stop, the response is not the loop's.
    The summary is printed all the same; the pair from the ARX fall-back, said so, no
    fitted plant."""
    _, summary = _run(_paper(1 / 32, 100.0), pilot="step:400")
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed"
    assert pitch.get("fitted_mass_kg") is None and pitch.get("pair_fit") in ("arx", None)
    assert pitch["overshoot"] < 0.9  # (held by the stop short of the static deflection)


def test_an_asynchronous_step_gives_the_designed_pair() -> None:
    """The pilot's step half a frame before a frame instant (case II): the fit takes the
    stick's open-loop half frame into the model, and finds the design's plant and pair."""
    _, summary = _run(_paper(1 / 32, 100.0), pilot="step:20@async")
    pitch = summary["axes"]["pitch"]
    assert pitch["case"] == "async" and pitch["pair_fit"] == "plant"
    assert pitch["omega_n"] == pytest.approx(pitch["design_omega_n"], rel=0.01)
    assert pitch["zeta"] == pytest.approx(pitch["design_zeta"], abs=0.01)
    assert pitch["fitted_mass_kg"] == pytest.approx(pitch["design_mass_kg"], rel=0.01)


def test_refused_design_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    # T = 1/32 with only the continuous damping: the law is unstable on its own
    assert main(["run", "--sim", "--mode", "compensated", "--damping", "59.84"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "compensated law refused" in err


def test_switching_legacy_to_compensated_while_engaged_is_bumpless() -> None:
    base = _paper(1 / 32, 110.0)
    legacy = dataclasses.replace(base, compensated=False)

    def switch(run, t):  # type: ignore[no-untyped-def]
        if abs(t - 2.0) < 1e-9:
            run.loop.request_mode(CommandMode.LEGACY, compensated=True)

    fault = Fault("switch", "", switch, lambda run: ("", True), pilot="sine:10@1.0",
                  duration_s=3.0, cross_process=False)
    run = run_in_process(fault, legacy)
    assert run.loop is not None and run.loop.feel_mode == "compensated"
    before = run.max_step_n(1.0, 1.95)
    around = run.max_step_n(1.95, 2.3)
    assert around < 3 * before + 0.5
    assert run.foreign_samples() == 0
