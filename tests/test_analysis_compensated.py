"""The compensated-mode design (issue 12) against independent routes.

* acceptance figures of the issue (paper stick, with and without the F-5E bob weight
  and 0.05 s actuator lag) at omega_c T / 2 pi = 0.1, 0.2 and the DMS T = 1/32 s;
* closed-loop poles against python-control (ZOH c2d of the stick, the designed
  discrete law as transfer functions, ``control.feedback``), nominal and mismatched;
* omega_n and zeta against a fine-step hybrid simulation (scipy ``expm`` on sub-steps,
  the law written out here from the module docstring), identified by an ARX fit;
* the mismatch margins, the fade and the stability guard.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from loader_rt.analysis import Loop, compensated
from loader_rt.errors import StabilityError

M, K = 1.042, 1751.26
F5E = {"bob_weight_n_per_rad": 44.48 * 1.1, "gearing_rad_per_m": 3.2808, "actuator_lag_s": 0.05}
CONFIGS = {"plain": {}, "f5e": F5E}


def _k_eff(cfg: dict[str, float]) -> float:
    return K + cfg.get("bob_weight_n_per_rad", 0.0) * cfg.get("gearing_rad_per_m", 0.0)


def _loop(cfg: dict[str, float], *, x: float | None = None, period: float | None = None,
          b_factor: float | None = None) -> Loop:
    """The paper stick; hardware damping b_c (continuous zeta = 0.7) up to
    omega_c T / 2 pi = 0.15, beyond that 2 b_c (what a stable law needs there)."""
    k_eff = _k_eff(cfg)
    wc = math.sqrt(k_eff / M)
    t = period if period is not None else x * 2 * math.pi / wc  # type: ignore[operator]
    if b_factor is None:
        b_factor = 1.0 if wc * t / (2 * math.pi) < 0.15 else 2.0
    return Loop(M, b_factor * 2 * 0.7 * math.sqrt(k_eff * M), K, t, **cfg)


CASES = [("plain", 0.1, None), ("plain", 0.2, None), ("plain", None, 1 / 32),
         ("f5e", 0.1, None), ("f5e", 0.2, None), ("f5e", None, 1 / 32)]
IDS = [f"{c}-{'T=1/32' if p else f'x={x}'}" for c, x, p in CASES]


@pytest.mark.parametrize(("cfg", "x", "period"), CASES, ids=IDS)
def test_acceptance_frequency_and_damping(cfg: str, x: float | None, period: float | None
                                          ) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], x=x, period=period))
    mode = compensated.stick_mode(des)
    ratio = mode.omega_n_rad_per_s / des.omega_c_rad_per_s
    abscissa = des.omega_c_rad_per_s * des.period_s / (2 * math.pi)
    assert ratio >= (0.95 if abscissa < 0.15 else 0.90)
    assert mode.zeta == pytest.approx(0.7, abs=0.05)
    assert mode.spectral_radius < 1 - compensated.DEFAULT_MIN_MARGIN
    # the static stiffness is exact: the step settles at 1 / (K + K1 K2)
    y = compensated.step_response(des, 400)
    assert y[-1] == pytest.approx(1.0, abs=1e-9)


def _control_loop(des: compensated.CompensatedDesign, m: float, b: float) -> control.StateSpace:
    t = des.period_s
    plant = control.ss([[0, 1], [0, -b / m]], [[0], [1 / m]], np.eye(2), [[0], [0]])
    pd = control.c2d(plant, t, method="zoh")
    d = des.order
    # q[n] = sum alpha_i x[n-i] + beta v[n-1] - sum e_i q[n-i], written in z^-1
    den = [1.0, *des.e]
    cx = control.tf([0.0, *des.alpha], den, t, inputs=1)
    cv = control.tf([0.0, des.beta] + [0.0] * (d - 1), den, t)
    pick_x = control.ss([], [], [], [[1.0, 0.0]], t)
    pick_v = control.ss([], [], [], [[0.0, 1.0]], t)
    ctrl = control.ss(cx) * pick_x + control.ss(cv) * pick_v
    if des.actuator_lag_s > 0:
        lag = control.c2d(control.tf([des.gearing_rad_per_m], [des.actuator_lag_s, 1]), t,
                          method="zoh")
        ctrl = ctrl + control.ss(des.bob_weight_n_per_rad * lag) * pick_x
    return control.feedback(pd, ctrl)


def _match(ours: np.ndarray, theirs: np.ndarray, tol: float) -> None:
    """Every pole of ours (away from 0) is among python-control's."""
    for p in ours[np.abs(ours) > 1e-3]:
        assert np.min(np.abs(theirs - p)) < tol, (p, theirs)


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("mass_factor", [1.0, 0.8, 1.2], ids=lambda f: f"mass*{f}")
def test_poles_match_python_control(cfg: str, mass_factor: float) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], period=1 / 32))
    m = M * mass_factor
    ours = compensated.closed_loop_poles(des, mass_kg=m)
    theirs = control.poles(_control_loop(des, m, des.hardware_damping_n_s_per_m))
    _match(ours, theirs, 1e-6)
    # python-control realises the two paths separately, so it has extra (hidden)
    # copies of the law's denominator roots; everything else is ours
    den_roots = np.roots([1.0, *des.e])
    for p in theirs[np.abs(theirs) > 1e-3]:
        near_ours = np.min(np.abs(ours - p)) < 1e-6
        near_den = np.min(np.abs(den_roots - p)) < 1e-6
        assert near_ours or near_den, p
    # and the stick mode from python-control's poles agrees within 1 %
    _wn, _zeta, poles = control.damp(_control_loop(des, m, des.hardware_damping_n_s_per_m),
                                   doprint=False)
    keep = [i for i, p in enumerate(poles) if np.min(np.abs(den_roots - p)) > 1e-6]
    s = np.log(np.asarray(poles)[keep].astype(complex)) / des.period_s
    osc = [x for x in s if 1e-9 < x.imag < 0.999 * math.pi / des.period_s]
    pair = min(osc, key=abs)
    mode = compensated.stick_mode(des, mass_kg=m)
    assert abs(pair) == pytest.approx(mode.omega_n_rad_per_s, rel=0.01)
    assert -pair.real / abs(pair) == pytest.approx(mode.zeta, rel=0.01)


def _hybrid_step(des: compensated.CompensatedDesign, m: float, n: int, sub: int = 64
                 ) -> np.ndarray:
    """x at the sampling instants; the continuous stick integrated exactly on sub-steps
    (scipy expm), the held force from the law written out from its docstring."""
    b, t, d = des.hardware_damping_n_s_per_m, des.period_s, des.order
    a = np.array([[0, 1, 0], [0, -b / m, 1 / m], [0, 0, 0]], dtype=float)
    step = np.linalg.matrix_power(expm(a * t / sub), sub)
    lag = des.actuator_lag_s > 0
    a4 = math.exp(-t / des.actuator_lag_s) if lag else 0.0
    a5 = des.gearing_rad_per_m * (1 - a4)
    state = np.array([0.0, 0.0, 1.0])
    xh, qh, de, v_prev = [0.0] * d, [0.0] * d, 0.0, 0.0
    out = []
    for _ in range(n):
        out.append(state[0])
        de = a4 * de + a5 * xh[0]
        q = sum(des.alpha[i] * xh[i] - des.e[i] * qh[i] for i in range(d)) + des.beta * v_prev
        f = q + (des.bob_weight_n_per_rad * de if lag else 0.0)
        xh, qh, v_prev = [state[0], *xh[:-1]], [q, *qh[:-1]], state[1]
        state[2] = 1.0 - f
        state = step @ state
    return np.array(out)


def _arx_mode(y: np.ndarray, order: int, t: float) -> tuple[float, float]:
    cols = [y[order - i - 1: y.size - i - 1] for i in range(order)]
    a = np.column_stack([*cols, np.ones(y.size - order)])
    coef, *_ = np.linalg.lstsq(a, y[order:], rcond=None)
    roots = np.roots(np.concatenate([[1.0], -coef[:order]]))
    s = np.log(roots[np.abs(roots) > 1e-3].astype(complex)) / t
    pair = min((x for x in s if 1e-9 < x.imag < 0.999 * math.pi / t), key=abs)
    return abs(pair), -pair.real / abs(pair)


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("mass_factor", [1.0, 1.2], ids=lambda f: f"mass*{f}")
def test_fine_step_simulation_matches_the_poles(cfg: str, mass_factor: float) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], period=1 / 32))
    m = M * mass_factor
    n = 30
    y = _hybrid_step(des, m, n)
    # the analysis recursion is the same loop at the samples
    np.testing.assert_allclose(compensated.step_response(des, n, mass_kg=m) / _k_eff(
        CONFIGS[cfg]), y, rtol=1e-7, atol=1e-12)
    order = des.order + 2 + (1 if des.actuator_lag_s > 0 else 0)
    wn, zeta = _arx_mode(y / y[-1], order, des.period_s)
    mode = compensated.stick_mode(des, mass_kg=m)
    assert wn == pytest.approx(mode.omega_n_rad_per_s, rel=0.01)
    assert zeta == pytest.approx(mode.zeta, rel=0.01)


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("mass_factor", [0.8, 1.2], ids=lambda f: f"mass*{f}")
def test_holds_with_the_plant_mass_20_percent_off(cfg: str, mass_factor: float) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], period=1 / 32))
    m = M * mass_factor
    mode = compensated.tracked_mode(des, mass_factor=mass_factor)
    assert mode.spectral_radius < 1.0
    assert mode.omega_n_rad_per_s / math.sqrt(_k_eff(CONFIGS[cfg]) / m) >= 0.9
    mg = compensated.margins(des)
    assert mg.mass_ratio[0] <= 0.8 and mg.mass_ratio[1] >= 1.2
    assert mg.mass_stable[0] <= mg.mass_ratio[0] and mg.mass_stable[1] >= mg.mass_ratio[1]


def test_mismatch_can_split_the_deadbeat_poles_into_a_slower_damped_pair() -> None:
    """Why the margins follow the designed pair by continuation: with the F-5E stick 20 %
    lighter the deadbeat poles and the lag pole form a new, heavily damped pair slower
    than the stick pair, which the generic 'slowest oscillatory pair' rule would pick."""
    des = compensated.design_compensated(_loop(F5E, period=1 / 32))
    generic = compensated.stick_mode(des, mass_kg=0.8 * M)
    tracked = compensated.tracked_mode(des, mass_factor=0.8)
    assert generic.zeta > 0.85 and generic.omega_n_rad_per_s < tracked.omega_n_rad_per_s
    assert tracked.zeta == pytest.approx(0.7, abs=0.1)
    # the tracked pair is still a pole of the loop (python-control)
    theirs = control.poles(_control_loop(des, 0.8 * M, des.hardware_damping_n_s_per_m))
    z = np.exp(tracked.pole_s * des.period_s)
    assert np.min(np.abs(theirs - z)) < 1e-6


def test_minimal_order_is_not_mass_robust_at_the_dms_period() -> None:
    # why order 4 is the default: order 2 places the same poles but loses the
    # frequency ratio when the stick is 20 % lighter than modelled
    des = compensated.design_compensated(_loop({}, period=1 / 32, b_factor=1.0), robust=(),
                                         allow_unstable_law=True)
    mode = compensated.tracked_mode(des, mass_factor=0.8)
    assert mode.omega_n_rad_per_s / math.sqrt(K / (0.8 * M)) < 0.9
    robust = compensated.design_compensated(_loop({}, period=1 / 32, b_factor=1.0),
                                            allow_unstable_law=True)
    mode = compensated.tracked_mode(robust, mass_factor=0.8)
    assert mode.omega_n_rad_per_s / math.sqrt(K / (0.8 * M)) > 0.95


@pytest.mark.parametrize("cfg", CONFIGS)
def test_fading_by_output_gain_is_stable(cfg: str) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], period=1 / 32))
    for g in np.linspace(0.02, 1.0, 50):
        assert compensated.stick_mode(des, gain=float(g)).spectral_radius < 1.0


def test_guard_refuses_a_law_unstable_on_its_own() -> None:
    # at the DMS period with only the continuous damping the law needs a pole at
    # |z| ~ 1.48 of its own: a clamped stick would run away
    loop = _loop({}, period=1 / 32, b_factor=1.0)
    with pytest.raises(StabilityError, match="law itself is unstable") as err:
        compensated.design_compensated(loop)
    assert "\n" not in str(err.value)
    des = compensated.design_compensated(loop, allow_unstable_law=True)
    assert np.max(np.abs(compensated.law_poles(des))) > 1.0
    assert compensated.stick_mode(des).spectral_radius < 1.0  # closed loop still fine
    good = compensated.design_compensated(_loop({}, period=1 / 32))
    assert np.max(np.abs(compensated.law_poles(good))) < 1.0


def test_guard_refuses_a_small_margin_with_one_line() -> None:
    with pytest.raises(StabilityError) as err:
        compensated.design_compensated(_loop(F5E, x=0.3, b_factor=1.0),
                                       allow_unstable_law=True)
    text = str(err.value)
    assert "\n" not in text and "actuator-lag" in text and "|z|" in text
    # a stricter margin refuses a design that the default accepts (its lag pole at 0.78)
    loop = _loop(F5E, x=0.25, b_factor=1.0)
    compensated.design_compensated(loop, allow_unstable_law=True)
    with pytest.raises(StabilityError, match="margin"):
        compensated.design_compensated(loop, min_margin=0.25, allow_unstable_law=True)


def test_frequency_response_tends_to_the_continuous_loop() -> None:
    # T -> 0: the hybrid response at 1 Hz approaches the all-analog loop
    des = compensated.design_compensated(_loop({}, x=0.005))
    s = compensated.summary(des, with_margins=False)
    assert abs(s["phase_lag_deg_1hz"]) < 0.05
    assert abs(s["stiffness_error_1hz"]) < 1e-3


def _hybrid_sine(des: compensated.CompensatedDesign, f_hz: float, seconds: int = 12,
                 window: int = 4, sub: int = 16) -> complex:
    """Steady-state fundamental X/F of x under F = sin(2 pi f t) with the law in the
    loop (exact sub-steps with scipy expm), projected over whole periods."""
    m, b, t, d = des.mass_kg, des.hardware_damping_n_s_per_m, des.period_s, des.order
    lag = des.actuator_lag_s > 0
    a4 = math.exp(-t / des.actuator_lag_s) if lag else 0.0
    a5 = des.gearing_rad_per_m * (1 - a4)
    w = 2 * math.pi * f_hz
    a = np.zeros((5, 5))  # [x, v, cos wt, sin wt, f]
    a[0, 1] = 1
    a[1, 1], a[1, 3], a[1, 4] = -b / m, 1 / m, -1 / m
    a[2, 3], a[3, 2] = -w, w
    h = t / sub
    step = expm(a * h)
    state = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    samples = round(seconds / t)
    xs = np.empty(samples * sub)
    xh, qh, de, v_prev = [0.0] * d, [0.0] * d, 0.0, 0.0
    for n in range(samples):
        de = a4 * de + a5 * xh[0]
        q = sum(des.alpha[i] * xh[i] - des.e[i] * qh[i] for i in range(d)) + des.beta * v_prev
        state[4] = q + (des.bob_weight_n_per_rad * de if lag else 0.0)
        xh, qh, v_prev = [state[0], *xh[:-1]], [q, *qh[:-1]], state[1]
        for j in range(sub):
            xs[n * sub + j] = state[0]
            state = step @ state
    times = np.arange(samples * sub) * h
    keep = times >= seconds - window
    x, tt = xs[keep], times[keep]
    return complex(2 * np.mean(x * np.sin(w * tt)), 2 * np.mean(x * np.cos(w * tt)))


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("f_hz", [1.0, 3.0])
def test_frequency_response_matches_hybrid_simulation(cfg: str, f_hz: float) -> None:
    des = compensated.design_compensated(_loop(CONFIGS[cfg], period=1 / 32))
    ours = complex(compensated.frequency_response(des, f_hz))
    sim = _hybrid_sine(des, f_hz)
    assert abs(sim - ours) / abs(ours) < 5e-4


@settings(max_examples=60, deadline=None)
@given(x=st.floats(0.01, 0.22), b_factor=st.floats(0.8, 3.0), zeta=st.floats(0.4, 0.95),
       mass=st.floats(0.3, 5.0), lag=st.sampled_from([0.0, 0.02, 0.05, 0.1]),
       bob=st.floats(0.0, 60.0))
def test_design_invariants(x: float, b_factor: float, zeta: float, mass: float, lag: float,
                           bob: float) -> None:
    """Whenever a design is returned: the target pair is a closed-loop pole, the static
    stiffness is exact, the free poles are at 0, and the law recursion settles at
    1 / (K + K1 K2)."""
    k2 = 3.2808
    k_eff = K + bob * k2
    t = x * 2 * math.pi / math.sqrt(k_eff / mass)
    loop = Loop(mass, b_factor * 2 * zeta * math.sqrt(k_eff * mass), K, t,
                bob_weight_n_per_rad=bob, gearing_rad_per_m=k2, actuator_lag_s=lag)
    try:
        des = compensated.design_compensated(loop, zeta, allow_unstable_law=True)
    except StabilityError:
        return
    poles = compensated.closed_loop_poles(des)
    assert np.min(np.abs(poles - des.target_pole_z)) < 1e-6
    k_x = K if lag > 0 else k_eff
    assert sum(des.alpha) == pytest.approx(k_x * (1 + sum(des.e)), rel=1e-9, abs=1e-6)
    assert int(np.sum(np.abs(poles) == 0.0)) == des.order
    mode = compensated.stick_mode(des, near_s=compensated.target_s(des))
    assert mode.omega_n_rad_per_s == pytest.approx(math.sqrt(k_eff / mass), rel=1e-7)
    assert mode.zeta == pytest.approx(zeta, rel=1e-7)
    y = compensated.step_response(des, 800)
    if mode.spectral_radius < 0.97:
        assert y[-1] == pytest.approx(1.0, abs=1e-6)
