"""The embedded flight model (JSBSim in-process) closing the loop with a pure
spring-stick: trimmed hands-off flight, static consistency of a steady pull,
q-feel following the model's dynamic pressure, determinism, silence, and
one-line errors for unknown aircraft and untrimmable conditions.

The stick is the brief's section 1 model, ``m x'' = F_pilot - b x' - K x - F_bob``,
integrated in fine steps inside each frame, with the bob-weight force computed
from the model's ``n_z`` at the end of frame ``n`` applied during frame ``n+1``
(the loop's one-frame delay, loader_rt.flight.model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from loader_rt.errors import ConfigError
from loader_rt.feel.schedule import evaluate, make_schedule
from loader_rt.flight.atmosphere import dynamic_pressure_from_cas_pa
from loader_rt.flight.bobweight import bob_weight, initial_bob_state
from loader_rt.flight.config import BobWeightMode, FlightConfig
from loader_rt.flight.jsbsim_model import JSBSimModel, aircraft_names
from loader_rt.flight.model import ControlInput, Controls, FlightModel, FlightState
from loader_rt.messages import Axis

M, B, K, KB = 1.042, 136.89, 1751.26, 44.48  # brief section 3: stick, Fig. 9 damping, 10 lb/g
TRAVEL = 0.15


@dataclass
class Run:
    x_m: list[float]
    states: list[FlightState]
    trim: FlightState


def fly(model: JSBSimModel, seconds: float, pilot_n: Callable[[float], float], *,
        bob_n_per_g: float = KB, mode: BobWeightMode = BobWeightMode.TOTAL) -> Run:
    """Close the loop: stick -> model -> n_z -> bob weight -> stick."""
    T = model.period_s
    inner = 16
    h = T / inner
    x = v = f_bob = 0.0
    bob = initial_bob_state(model.trim_state.n_z_g)
    xs, states = [], []
    for n in range(round(seconds / T)):
        t = n * T
        s = model.step(Controls(t, {Axis.PITCH: ControlInput(x, v)}))
        f_p = pilot_n(t)
        for _ in range(inner):  # semi-implicit Euler, h << 1/omega_c
            v += h * (f_p - B * v - K * x - f_bob) / M
            x += h * v
        bob, force = bob_weight(mode, bob_n_per_g, s.n_z_g, bob, period_s=T)
        f_bob = force.total_n
        xs.append(x)
        states.append(s)
    return Run(xs, states, model.trim_state)


def fixed_stick(model: JSBSimModel, seconds: float, x_of_t: Callable[[float], float]) -> list[FlightState]:
    T = model.period_s
    return [model.step(Controls(n * T, {Axis.PITCH: ControlInput(x_of_t(n * T))}))
            for n in range(round(seconds / T))]


def smooth_ramp(t: float, rise_s: float) -> float:
    r = min(1.0, max(0.0, t / rise_s))
    return r * r * (3.0 - 2.0 * r)


def test_it_is_a_flight_model() -> None:
    assert isinstance(JSBSimModel(FlightConfig(), 1 / 32), FlightModel)


@pytest.mark.parametrize("period_s", [1 / 32, 0.001], ids=["32Hz", "1kHz"])
def test_hands_off_after_trim_stays_trimmed(period_s: float) -> None:
    model = JSBSimModel(FlightConfig(aircraft="T38", altitude_ft=10_000, airspeed_kts=300),
                        period_s)
    assert model.substeps == (4 if period_s > 0.01 else 1)
    run = fly(model, 10.0, lambda t: 0.0)
    n_z = np.array([s.n_z_g for s in run.states])
    assert run.states[-1].time_s == pytest.approx(10.0, abs=1e-9)
    assert np.max(np.abs(n_z - 1.0)) < 0.05
    assert np.max(np.abs(run.x_m)) < 0.02 * TRAVEL  # rest position is the centre: trim is on the surface
    # the trim is the simulator's, reported, and not moved by flying hands-off
    assert run.trim.pitch_trim_norm != 0.0
    assert {s.pitch_trim_norm for s in run.states} == {run.trim.pitch_trim_norm}
    assert not any(s.on_ground for s in run.states)
    assert abs(run.states[-1].calibrated_airspeed_m_per_s - 300 * 1852 / 3600) < 1.0


def test_pull_is_nose_up_and_time_advances_by_whole_frames() -> None:
    model = JSBSimModel(FlightConfig(), 1 / 64)
    states = fixed_stick(model, 1.0, lambda t: 0.01)
    assert states[-1].n_z_g > 1.2
    assert states[-1].elevator_norm < model.trim_state.elevator_norm  # JSBSim: -1 is trailing edge up
    times = [s.time_s for s in states]
    assert times == pytest.approx([(n + 1) / 64 for n in range(64)], abs=1e-9)


def test_same_inputs_same_numbers() -> None:
    def history() -> list[tuple[float, ...]]:
        model = JSBSimModel(FlightConfig(), 1 / 32)
        return [(s.n_z_g, s.dynamic_pressure_pa, s.time_s)
                for s in fixed_stick(model, 3.0, lambda t: 0.01 * math.sin(2 * t))]
    assert history() == history()


@pytest.mark.parametrize(("aircraft", "bob_n_per_g", "rise_s", "at_s"), [
    ("f16", KB, 1.0, 4.0),
    ("T38", KB / 2, 4.0, 5.0),
], ids=["f16-10lb/g", "T38-5lb/g"])
def test_static_consistency_of_a_steady_pull(aircraft: str, bob_n_per_g: float, rise_s: float,
                                             at_s: float) -> None:
    """Stick displacement = pilot force / (K + K_b dn_z/dx), with dn_z/dx measured
    on the model stick-fixed (same smooth ramp, same instant), within 3 %.

    "Steady" needs the stick-free pitch motion settled before the phugoid
    drifts: the F-16's flight control system damps its pitch response, so a
    short ramp and 4 s suffice; the T38 with a bob weight has a stick-free
    pitch oscillation of ~2.5 s period, so it gets the paper's smaller bob
    weight (5 lb/g) and a slow force ramp. (With 10 lb/g the T38's n_z is not
    steady to 3 % before the phugoid moves it.)
    """
    cfg = FlightConfig(aircraft=aircraft, altitude_ft=10_000, airspeed_kts=300)
    T, force_n = 1 / 64, 10.0
    run = fly(JSBSimModel(cfg, T), at_s, lambda t: force_n * smooth_ramp(t, rise_s),
              bob_n_per_g=bob_n_per_g, mode=BobWeightMode.MANOEUVRE)
    x_pull = run.x_m[-1]
    # the stick is steady: no longer moving
    assert abs(run.x_m[-1] - run.x_m[-33]) < 0.03 * x_pull
    # dn_z/dx of the model, stick fixed at that displacement, same ramp and time
    fixed = JSBSimModel(cfg, T)
    states = fixed_stick(fixed, at_s, lambda t: x_pull * smooth_ramp(t, rise_s))
    dnz_dx = (states[-1].n_z_g - fixed.trim_state.n_z_g) / x_pull
    assert dnz_dx > 10.0  # a real manoeuvre gradient, the bob weight matters
    k_eff = K + bob_n_per_g * dnz_dx
    assert x_pull == pytest.approx(force_n / k_eff, rel=0.03)
    # and the bob weight changed the answer by far more than the tolerance
    assert abs(force_n / K - x_pull) > 0.2 * x_pull


def test_q_feel_follows_the_models_dynamic_pressure_in_a_speed_change() -> None:
    """A sustained pull climbs and bleeds speed; the scheduled gradient tracks
    the model's q through the table every frame."""
    q_pts, k_pts = (10_000.0, 12_500.0, 15_000.0), (1_200.0, 1_751.26, 2_300.0)
    sched = make_schedule("dynamic_pressure_pa", q_pts, k_pts)
    model = JSBSimModel(FlightConfig(altitude_ft=10_000, airspeed_kts=300), 1 / 32)
    states = fixed_stick(model, 12.0, lambda t: 0.012 * smooth_ramp(t, 1.0))
    q = np.array([s.dynamic_pressure_pa for s in states])
    assert q[0] > 14_000 and q.min() < 11_500  # a real speed change through the table
    k = np.array([evaluate(sched, s.dynamic_pressure_pa).gradient_n_per_m for s in states])
    np.testing.assert_allclose(k, np.interp(q, q_pts, k_pts), rtol=1e-12)
    assert k.max() - k.min() > 500.0
    # the model's q agrees with the standard-atmosphere q of its own CAS and altitude
    for s in states[::16]:
        assert s.dynamic_pressure_pa == pytest.approx(
            dynamic_pressure_from_cas_pa(s.calibrated_airspeed_m_per_s, s.altitude_m), rel=0.02)


def test_jsbsim_is_silent_and_writes_no_files(capfd: pytest.CaptureFixture[str],
                                             tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    # c172x's aircraft file has its own CSV <output> directive
    model = JSBSimModel(FlightConfig(aircraft="c172x", altitude_ft=4_000, airspeed_kts=100), 0.01)
    for n in range(10):
        model.step(Controls(n * 0.01))
    with pytest.raises(ConfigError):
        JSBSimModel(FlightConfig(aircraft="T38", airspeed_kts=60), 0.01)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert list(tmp_path.iterdir()) == []


def test_unknown_aircraft_lists_valid_names() -> None:
    names = aircraft_names()
    assert {"T38", "f16", "c172x"} <= set(names)
    with pytest.raises(ConfigError) as info:
        JSBSimModel(FlightConfig(aircraft="T-38"), 1 / 32)
    text = str(info.value)
    assert "\n" not in text and "'T-38'" in text and "T38" in text and "f16" in text
    with pytest.raises(ConfigError, match="unknown aircraft"):
        JSBSimModel(FlightConfig(aircraft="../T38/T38"), 1 / 32)


def test_untrimmable_condition_is_named() -> None:
    with pytest.raises(ConfigError) as info:
        JSBSimModel(FlightConfig(aircraft="T38", altitude_ft=10_000, airspeed_kts=60), 1 / 32)
    text = str(info.value)
    assert "\n" not in text
    assert "cannot trim" in text and "10000 ft" in text and "60 kt" in text
