"""Pure plant dynamics against independent references (scipy expm / solve_ivp, closed forms)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from loader_rt.plant.dynamics import (
    ZERO_PILOT,
    ConstantPilot,
    Drive,
    Law,
    PilotForce,
    PlantParams,
    PlantState,
    advance,
    discretise,
    stop_force,
)
from loader_rt.plant.pilot import Sine, Step

M = 1.042  # brief section 3
K = 1751.26
B_HW = 10.0


def run(params: PlantParams, drive: Drive, pilot: PilotForce, duration_s: float,
        dt_s: float = 1e-3, state: PlantState | None = None) -> tuple[np.ndarray, list[PlantState]]:
    s = state or PlantState()
    n = round(duration_s / dt_s)
    out = []
    for i in range(n):
        s = advance(s, params, drive, pilot, i * dt_s, (i + 1) * dt_s)
        out.append(s)
    return np.arange(1, n + 1) * dt_s, out


def reference(pilot: PilotForce, k: float, c: float, t_end: float, ts: np.ndarray,
              z0: tuple[float, float] = (0.0, 0.0), breaks: tuple[float, ...] = ()) -> np.ndarray:
    """m x'' + c x' + k x = F_pilot by DOP853 at tight tolerance, piecewise across breaks."""
    def f(t: float, z: np.ndarray) -> list[float]:
        return [z[1], (pilot.force_n(t) - k * z[0] - c * z[1]) / M]

    edges = [0.0, *(t for t in breaks if 0.0 < t < t_end), t_end]
    xs = np.empty_like(ts)
    z = np.array(z0, dtype=float)
    for a, b in itertools.pairwise(edges):
        sol = solve_ivp(f, (a, b), z, method="DOP853", rtol=1e-12, atol=1e-15,
                        dense_output=True)
        sel = (ts >= a) & (ts <= b)
        xs[sel] = sol.sol(ts[sel])[0]
        z = sol.y[:, -1]
    return xs


@pytest.mark.parametrize(
    ("c", "k", "h"),
    [(171.04, 1751.26, 1e-4), (0.0, 0.0, 1e-3), (0.0, 1e5, 0.03), (171.04, 0.0, 0.03125),
     (5.0, 1e5, 0.001), (300.0, 10.0, 0.5)],
    ids=["dms", "free-mass", "undamped-stiff", "legacy-frame", "stop", "overdamped-long"],
)
def test_discretise_matches_augmented_expm(c: float, k: float, h: float) -> None:
    a = np.array([[0.0, 1.0], [-k / M, -c / M]])
    aug = np.zeros((4, 4))
    aug[:2, :2] = a * h
    aug[:2, 2] = np.array([0.0, 1.0 / M]) * h
    aug[2, 3] = 1.0
    e = expm(aug)  # [[Phi, G0, G1], [0, 1, 1], [0, 0, 1]] for an input u0 + du s/h
    want = np.r_[e[:2, :2].ravel(), e[:2, 2], e[:2, 3]]
    got = np.array(discretise(M, c, k, h))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)


def test_free_response_of_passive_hardware_matches_closed_form() -> None:
    p = PlantParams(M, 171.04)
    ts, states = run(p, Drive(), ZERO_PILOT, 0.05, state=PlantState(0.01, 0.3))
    decay = np.exp(-171.04 * ts / M)
    v = 0.3 * decay
    x = 0.01 + 0.3 * M / 171.04 * (1.0 - decay)
    np.testing.assert_allclose([s.velocity_m_per_s for s in states], v, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose([s.position_m for s in states], x, rtol=1e-12)


def test_held_force_matches_paper_recursion_coefficients() -> None:
    # Brief section 2: over one period T with u held, x += m a1 x' + a2 u, x' = a3 x' + a1 u.
    b, t = 171.04, 1 / 32
    a3 = math.exp(-b * t / M)
    a1 = (1 - a3) / b
    a2 = (t - M * a1) / b
    p = PlantParams(M, b, inner_step_s=t)
    s0 = PlantState(0.002, -0.05)
    s1 = advance(s0, p, Drive(Law.force(-10.0)), ZERO_PILOT, 0.0, t)
    u = 0.0 - (-10.0)  # pilot minus loader force
    assert s1.position_m == pytest.approx(0.002 + M * a1 * -0.05 + a2 * u, rel=1e-12)
    assert s1.velocity_m_per_s == pytest.approx(a3 * -0.05 + a1 * u, rel=1e-12)


@pytest.mark.parametrize("b", [0.0, 59.835, 171.04], ids=["undamped", "zeta0.7", "fig8"])
def test_ideal_gradient_free_response_is_the_continuous_oscillator(b: float) -> None:
    p = PlantParams(M, B_HW, ideal_continuous=True)
    c = B_HW + b
    ts, states = run(p, Drive(Law.gradient(K, b)), ZERO_PILOT, 0.3, state=PlantState(0.02, 0.0))
    wn = math.sqrt(K / M)
    zeta = c / (2 * math.sqrt(K * M))
    if zeta < 1:
        wd = wn * math.sqrt(1 - zeta**2)
        x = 0.02 * np.exp(-zeta * wn * ts) * (np.cos(wd * ts) + zeta * wn / wd * np.sin(wd * ts))
    else:
        r1 = -zeta * wn + wn * math.sqrt(zeta**2 - 1)
        r2 = -zeta * wn - wn * math.sqrt(zeta**2 - 1)
        x = 0.02 * (r2 * np.exp(r1 * ts) - r1 * np.exp(r2 * ts)) / (r2 - r1)
    got = np.array([s.position_m for s in states])
    assert np.max(np.abs(got - x)) <= 1e-6 * 0.02


@pytest.mark.parametrize(
    "pilot",
    [Step(20.0, 0.0), Step(20.0, 0.0123), Step(-15.0, 0.0314159)],
    ids=["step-at-sample", "step-offset", "step-offset-negative"],
)
def test_ideal_gradient_step_response_matches_continuous_to_1e6(pilot: Step) -> None:
    b = 59.835
    p = PlantParams(M, B_HW, ideal_continuous=True)
    ts, states = run(p, Drive(Law.gradient(K, b)), pilot, 0.25)
    ref = reference(pilot, K, B_HW + b, 0.25, ts, breaks=(pilot.t_step_s,))
    got = np.array([s.position_m for s in states])
    assert np.max(np.abs(got - ref)) <= 1e-6 * np.max(np.abs(ref))
    # static value F/K reached
    assert got[-1] == pytest.approx(pilot.amplitude_n / K, rel=1e-3)


def test_realistic_inner_rate_converges_to_continuous() -> None:
    b = 59.835
    pilot = Step(20.0, 0.0)
    ts = np.arange(1, 201) * 1e-3
    ref = reference(pilot, K, B_HW + b, 0.2, ts)
    errors = []
    for rate in (1e3, 1e4, 1e5):
        p = PlantParams(M, B_HW, inner_step_s=1 / rate, ideal_continuous=False)
        _, states = run(p, Drive(Law.gradient(K, b)), pilot, 0.2)
        got = np.array([s.position_m for s in states])
        errors.append(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    # Sampling the law and holding it for h is a delay of about h/2: first order in h.
    assert errors[0] > 5 * errors[1] > 25 * errors[2]
    assert errors[1] < 2e-3
    assert errors[2] < 2e-4


def test_sine_pilot_first_order_hold_converges_second_order() -> None:
    b = 59.835
    pilot = Sine(10.0, 7.0)
    ts = np.arange(1, 101) * 1e-3
    ref = reference(pilot, K, B_HW + b, 0.1, ts)
    errors = []
    for h in (1e-3, 1e-4):
        p = PlantParams(M, B_HW, inner_step_s=h, ideal_continuous=True)
        _, states = run(p, Drive(Law.gradient(K, b)), pilot, 0.1)
        got = np.array([s.position_m for s in states])
        errors.append(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    assert errors[1] < errors[0] / 50  # second order: x10 rate -> ~x100 smaller error
    # FOH error of a sine ~ (omega h)^2 / 12 = 1.6e-6 at 7 Hz, h = 0.1 ms
    assert errors[1] < 3e-6


# --------------------------------------------------------------------------- hardware features


def test_stick_held_below_breakout_and_moves_above() -> None:
    p = PlantParams(M, B_HW, friction_n=8.0, breakout_n=12.0)
    _, held = run(p, Drive(), ConstantPilot(11.9), 0.1)
    assert all(s.position_m == 0.0 and s.velocity_m_per_s == 0.0 and s.stuck for s in held)
    ts, moving = run(p, Drive(), ConstantPilot(15.0), 0.05, state=PlantState(stuck=True))
    # Kinetic friction 8 N opposes the motion: the net force is 7 N (closed form, c = B_HW).
    f_net, c = 7.0, B_HW
    x = f_net / c * ts - f_net * M / c**2 * (1 - np.exp(-c * ts / M))
    got = np.array([s.position_m for s in moving])
    np.testing.assert_allclose(got, x, rtol=1e-9)
    assert not moving[-1].stuck


def test_stick_sticks_again_when_velocity_crosses_zero() -> None:
    p = PlantParams(M, B_HW, friction_n=5.0, breakout_n=8.0)
    _, states = run(p, Drive(), ZERO_PILOT, 0.5, state=PlantState(0.0, 0.2))
    stop_index = next(i for i, s in enumerate(states) if s.stuck)
    rest = states[stop_index:]
    assert all(s.stuck and s.velocity_m_per_s == 0.0 for s in rest)
    assert len({s.position_m for s in rest}) == 1
    # Stopping distance of m x'' = -c x' - mu from v0 (closed form, t_stop where v = 0).
    mu, c, v0 = 5.0, B_HW, 0.2
    t_stop = M / c * math.log(1 + c * v0 / mu)
    x_stop = (M / c) * (v0 + mu / c) * (1 - math.exp(-c * t_stop / M)) - mu / c * t_stop
    assert rest[0].position_m == pytest.approx(x_stop, rel=2e-3)


def test_spring_with_friction_settles_inside_the_breakout_band() -> None:
    p = PlantParams(M, B_HW, friction_n=6.0, breakout_n=6.0, ideal_continuous=True)
    _, states = run(p, Drive(Law.gradient(K, 5.0)), ZERO_PILOT, 1.0,
                    state=PlantState(0.03, 0.0))
    last = states[-1]
    assert last.stuck
    assert abs(K * last.position_m) <= 6.0 + 1e-9
    assert abs(last.position_m) < 0.03  # it did move (spring force 52 N > breakout)


def test_end_stop_limits_travel() -> None:
    p = PlantParams(M, 171.04, travel_m=0.1, stop_gradient_n_per_m=1e5)
    _, states = run(p, Drive(), ConstantPilot(200.0), 1.0)
    xs = np.array([s.position_m for s in states])
    # Impact at no more than the terminal speed F/c: penetration bounded by the
    # undamped spring's sqrt(m v^2 / k) plus twice the static deflection.
    v_max = 200.0 / 171.04
    assert 0.1 < xs.max() < 0.1 + math.sqrt(M * v_max**2 / 1e5) + 2 * 200.0 / 1e5
    assert xs[-1] == pytest.approx(0.1 + 200.0 / 1e5, rel=1e-6)
    assert stop_force(p, xs[-1]) == pytest.approx(200.0, rel=1e-6)
    assert stop_force(p, 0.05) == 0.0
    assert stop_force(p, -0.11) == pytest.approx(-1000.0)


@pytest.mark.parametrize("ideal", [True, False], ids=["ideal", "inner-rate"])
def test_dead_band_removes_spring_force_near_centre(ideal: bool) -> None:
    d = 0.01
    p = PlantParams(M, 50.0, dead_band_m=d, ideal_continuous=ideal)
    law = Law.gradient(K, 20.0, centre_m=0.002)
    # Inside the band the spring does not push back: no force at 0.008 from the centre.
    assert law.value_n(0.002 + 0.008, 0.0, d) == 0.0
    assert law.value_n(0.002 + 0.015, 0.0, d) == pytest.approx(K * 0.005)
    _, states = run(p, Drive(law), ConstantPilot(10.0), 1.0)
    assert states[-1].position_m == pytest.approx(0.002 + d + 10.0 / K, rel=1e-5)


@pytest.mark.parametrize("ideal", [True, False], ids=["ideal", "inner-rate"])
def test_force_limit_saturates_loader_force(ideal: bool) -> None:
    p = PlantParams(M, 50.0, force_limit_n=30.0, ideal_continuous=ideal)
    _, states = run(p, Drive(Law.gradient(K, 0.0)), ConstantPilot(60.0), 0.3)
    forces = np.array([s.law_force_n for s in states])
    assert forces.max() <= 30.0 + 1e-12
    assert forces[-1] == pytest.approx(30.0)
    # Net force 30 N against damping 50 N s/m: terminal velocity 0.6 m/s.
    assert states[-1].velocity_m_per_s == pytest.approx(0.6, rel=1e-3)


def test_slew_limit_ramps_a_force_step() -> None:
    p = PlantParams(M, 50.0, slew_limit_n_per_s=1000.0, travel_m=10.0)
    _, states = run(p, Drive(Law.force(100.0)), ZERO_PILOT, 0.2)
    forces = np.array([s.law_force_n for s in states])
    ts = np.arange(1, 201) * 1e-3
    np.testing.assert_allclose(forces, np.minimum(1000.0 * ts, 100.0), atol=1e-9)


def test_fade_blends_without_force_step() -> None:
    p = PlantParams(M, 50.0)
    drive = Drive(target=Law.force(40.0), start=Law.spring(300.0, 150.0), fade_start_s=0.0,
                  fade_s=0.2)
    _, states = run(p, drive, ZERO_PILOT, 0.3, dt_s=1e-4)
    forces = np.array([0.0] + [s.law_force_n for s in states])
    # No step: every 0.1 ms change is a small fraction of the 40 N being faded in ...
    assert np.max(np.abs(np.diff(forces))) < 0.002 * 40.0
    assert forces[-1] == pytest.approx(40.0)
    # ... whereas without the fade the whole 40 N arrives in one sample.
    _, hard = run(p, Drive(Law.force(40.0)), ZERO_PILOT, 0.01, dt_s=1e-4)
    assert hard[0].law_force_n == 40.0
