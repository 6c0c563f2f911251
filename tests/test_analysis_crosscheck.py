"""Independent cross-checks of the sampled-loop model.

* closed-loop poles and the zeta = 0.7 damping against python-control
  (ZOH c2d of the plant, a one-sample delay and the ZOH actuator lag in the
  feedback, closed with ``control.feedback``);
* cases I and II against a direct hybrid simulation with scipy's ``expm``
  (step at a sampling instant / at the mid-point between samples);
* the fundamental-harmonic frequency response against a hybrid simulation
  with a sinusoidal stick force, run to steady state and projected over
  whole periods.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from loader_rt.analysis import (
    Loop,
    closed_loop_poles,
    sampled_damping,
    sampled_frequency_response,
    sampled_stick_mode,
    step_response,
)

M, K = 1.042, 1751.26
OMEGA_C = math.sqrt(K / M)
CONFIGS = {
    "plain": {},
    "bob": {"bob_weight_n_per_rad": 48.93, "gearing_rad_per_m": 3.2808},
    "bob-lag": {"bob_weight_n_per_rad": 48.93, "gearing_rad_per_m": 3.2808,
                "actuator_lag_s": 0.05},
    "software-damping": {"software_damping_n_s_per_m": 15.0},
}
ABSCISSA = (0.005, 0.05, 0.1, 0.2, 0.25)


def _control_loop(b: float, t: float, cfg: dict[str, float]) -> control.StateSpace:
    plant = control.ss([[0, 1], [0, -b / M]], [[0], [1 / M]], np.eye(2), [[0], [0]])
    pd = control.c2d(plant, t, method="zoh")
    delay = control.tf([1], [1, 0], t)
    k1 = cfg.get("bob_weight_n_per_rad", 0.0)
    k2 = cfg.get("gearing_rad_per_m", 0.0)
    tau = cfg.get("actuator_lag_s", 0.0)
    b1 = cfg.get("software_damping_n_s_per_m", 0.0)
    if tau > 0:
        lag = control.c2d(control.tf([k2], [tau, 1]), t, method="zoh")
    else:
        lag = k2 * delay
    dx = control.ss(K * delay + k1 * lag)
    pick_x = control.ss([], [], [], [[1.0, 0.0]], t)
    ctrl = dx * pick_x
    if b1:
        pick_v = control.ss([], [], [], [[0.0, 1.0]], t)
        ctrl = ctrl + control.ss(b1 * delay) * pick_v
    return control.feedback(pd, ctrl)


def _control_zeta(b: float, t: float, cfg: dict[str, float]) -> float:
    wn, zeta, poles = control.damp(_control_loop(b, t, cfg), doprint=False)
    nyquist = math.pi / t
    best = None
    for w, z, p in zip(wn, zeta, poles, strict=True):
        s = np.log(complex(p)) / t
        oscillatory = abs(complex(p).imag) > 1e-9 and 0 < s.imag < 0.999 * nyquist
        if oscillatory and (best is None or w < best[0]):
            best = (w, z)
    return 1.5 if best is None else float(best[1])  # no oscillatory pair: overdamped


def _nonzero_sorted(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=complex)
    p = p[np.abs(p) > 1e-7]
    return p[np.lexsort((p.imag, p.real))]


@pytest.mark.parametrize("cfg_name", CONFIGS)
@pytest.mark.parametrize("x", ABSCISSA, ids=lambda v: f"wcT/2pi={v}")
def test_poles_match_python_control(cfg_name: str, x: float) -> None:
    cfg = CONFIGS[cfg_name]
    t = x * 2 * math.pi / OMEGA_C
    for b in (70.0, 180.0):
        ours = _nonzero_sorted(closed_loop_poles(Loop(M, b, K, t, **cfg)))
        theirs = _nonzero_sorted(control.poles(_control_loop(b, t, cfg)))
        assert ours.shape == theirs.shape
        np.testing.assert_allclose(ours, theirs, atol=1e-7)


@pytest.mark.parametrize("cfg_name", ["plain", "bob-lag"])
@pytest.mark.parametrize("x", ABSCISSA, ids=lambda v: f"wcT/2pi={v}")
def test_b_sampled_matches_python_control_root_finding(cfg_name: str, x: float) -> None:
    cfg = CONFIGS[cfg_name]
    t = x * 2 * math.pi / OMEGA_C
    ours = float(sampled_damping(Loop(M, 0.0, K, t, **cfg), 0.7))
    # python-control route: scan for a bracket, then brentq on control.damp's zeta
    grid = np.geomspace(20.0, 2000.0, 80)
    values = [_control_zeta(b, t, cfg) - 0.7 for b in grid]
    i = next(j for j in range(len(grid) - 1) if values[j] < 0 <= values[j + 1])
    theirs = brentq(lambda b: _control_zeta(b, t, cfg) - 0.7, grid[i], grid[i + 1], xtol=1e-9)
    assert ours == pytest.approx(theirs, rel=1e-6)
    assert float(sampled_stick_mode(Loop(M, ours, K, t, **cfg)).zeta) == pytest.approx(0.7,
                                                                                     abs=1e-6)


# --------------------------------------------------------------------------- hybrid simulation


def _hybrid_step(loop_kwargs: dict[str, float], b: float, t: float, arrival_s: float,
                 n: int, sub: int = 32) -> np.ndarray:
    """x at the sampling instants 0, T, 2T, ...; unit force from ``arrival_s`` (<= 0).

    Continuous plant integrated exactly with scipy's expm on sub-steps; the
    digital computer samples x, x' at nT and holds its output from nT on.
    """
    k1 = loop_kwargs.get("bob_weight_n_per_rad", 0.0)
    k2 = loop_kwargs.get("gearing_rad_per_m", 0.0)
    tau = loop_kwargs.get("actuator_lag_s", 0.0)
    b1 = loop_kwargs.get("software_damping_n_s_per_m", 0.0)
    a4 = math.exp(-t / tau) if tau > 0 else 0.0
    a5 = k2 * (1 - a4)
    # state [x, v, u]: u = applied force (F - f), held piecewise constant
    a = np.array([[0, 1, 0], [0, -b / M, 1 / M], [0, 0, 0]], dtype=float)
    h = t / sub
    step = expm(a * h)
    state = np.array([0.0, 0.0, 1.0])
    for _ in range(round(-arrival_s / h)):  # open loop until the first sample
        state = step @ state
    xs, x_prev, v_prev, de = [], 0.0, 0.0, 0.0
    for _ in range(n):
        x_now, v_now = state[0], state[1]
        xs.append(x_now)
        de = a4 * de + a5 * x_prev
        state[2] = 1.0 - (K * x_prev + b1 * v_prev + k1 * de)
        x_prev, v_prev = x_now, v_now
        for _ in range(sub):
            state = step @ state
    return np.array(xs)


@pytest.mark.parametrize("cfg_name", CONFIGS)
def test_case_two_matches_hybrid_simulation_with_mid_period_step(cfg_name: str) -> None:
    cfg = CONFIGS[cfg_name]
    t, b, n = 1 / 32, 150.0, 120
    loop = Loop(M, b, K, t, **cfg)
    ours = step_response(loop, n, case="async").position[...] / loop.k_total
    hybrid = _hybrid_step(cfg, b, t, arrival_s=-t / 2, n=n)
    np.testing.assert_allclose(ours, hybrid, rtol=1e-9, atol=1e-12)
    # and case I is the same simulation with the step at a sampling instant
    sync = step_response(loop, n, case="sync").position / loop.k_total
    np.testing.assert_allclose(sync, _hybrid_step(cfg, b, t, arrival_s=0.0, n=n),
                               rtol=1e-9, atol=1e-12)


def test_case_two_is_between_the_extreme_arrival_times() -> None:
    # The delay is T (step just before a sample) to 2T (just after): the mean
    # (3T/2) response lies between the two extremes early on.
    t, b, n = 1 / 32, 150.0, 6
    early = _hybrid_step({}, b, t, arrival_s=-t * 31 / 32, n=n)
    late = _hybrid_step({}, b, t, arrival_s=-t / 32, n=n)
    mid = step_response(Loop(M, b, K, t), n, case="async").position / K
    assert np.all((mid[1:] - late[1:]) * (early[1:] - mid[1:]) > 0)


def _hybrid_sine(cfg: dict[str, float], b: float, t: float, f_hz: float,
                 seconds: int = 14, window: int = 4, sub: int = 16) -> complex:
    """Steady-state fundamental X/F of x under F = sin(2 pi f t), by projection."""
    k1 = cfg.get("bob_weight_n_per_rad", 0.0)
    k2 = cfg.get("gearing_rad_per_m", 0.0)
    tau = cfg.get("actuator_lag_s", 0.0)
    b1 = cfg.get("software_damping_n_s_per_m", 0.0)
    a4 = math.exp(-t / tau) if tau > 0 else 0.0
    a5 = k2 * (1 - a4)
    w = 2 * math.pi * f_hz
    # state [x, v, cos wt, sin wt, f]; v' = (sin wt - f - b v) / m
    a = np.zeros((5, 5))
    a[0, 1] = 1
    a[1, 1], a[1, 3], a[1, 4] = -b / M, 1 / M, -1 / M
    a[2, 3], a[3, 2] = -w, w
    h = t / sub
    step = expm(a * h)
    state = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    samples = round(seconds / t)
    xs = np.empty(samples * sub)
    x_prev = v_prev = de = 0.0
    for n in range(samples):
        de = a4 * de + a5 * x_prev
        x_now, v_now = state[0], state[1]
        state[4] = K * x_prev + b1 * v_prev + k1 * de
        x_prev, v_prev = x_now, v_now
        for j in range(sub):
            xs[n * sub + j] = state[0]
            state = step @ state
    times = np.arange(samples * sub) * h
    keep = times >= seconds - window
    x, tt = xs[keep], times[keep]
    sin_part = 2 * np.mean(x * np.sin(w * tt))
    cos_part = 2 * np.mean(x * np.cos(w * tt))
    return complex(sin_part, cos_part)


@pytest.mark.parametrize("cfg_name", CONFIGS)
@pytest.mark.parametrize("f_hz", [1.0, 3.0])
def test_frequency_response_matches_hybrid_simulation(cfg_name: str, f_hz: float) -> None:
    cfg = CONFIGS[cfg_name]
    t, b = 1 / 32, 185.0
    ours = complex(sampled_frequency_response(Loop(M, b, K, t, **cfg), f_hz))
    sim = _hybrid_sine(cfg, b, t, f_hz)
    assert abs(sim - ours) / abs(ours) < 2e-4
