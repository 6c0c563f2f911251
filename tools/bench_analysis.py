"""Benchmark loader_rt.analysis against a straightforward per-point python-control route.

    python tools/bench_analysis.py

Both are measured in the same run. The slow baseline is run on a subset of
points and scaled linearly to the full count (it is a per-point loop, so the
scaling is exact up to noise); the script says which subset it used.
"""

from __future__ import annotations

import math
import time

import control
import numpy as np
from scipy.optimize import brentq

from loader_rt.analysis import Loop, estimate, step_response
from loader_rt.analysis.paper import GRADIENT_N_PER_M, MASS_KG, chart_family

CHART_POINTS = 100  # per gradient, three gradients
STEP_BATCH = 10_000
STEP_SAMPLES = 2_000


def _best(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _control_closed_loop(b: float, k: float, t: float) -> control.StateSpace:
    plant = control.ss([[0, 1], [0, -b / MASS_KG]], [[0], [1 / MASS_KG]], [[1, 0]], [[0]])
    return control.feedback(control.c2d(plant, t), k * control.tf([1], [1, 0], t))


def _control_zeta(b: float, k: float, t: float) -> float:
    wn, zeta, poles = control.damp(_control_closed_loop(b, k, t), doprint=False)
    cands = [(w, z) for w, z, p in zip(wn, zeta, poles, strict=True)
             if complex(p).imag > 1e-9 and np.log(complex(p)).imag < 0.999 * math.pi]
    return min(cands)[1] if cands else 1.5


def _control_design_point(k: float, t: float) -> tuple[float, float]:
    """Per point: stable-min damping and b_0.7 by scalar root finding on python-control poles."""
    def radius(b: float) -> float:
        return float(np.max(np.abs(control.poles(_control_closed_loop(b, k, t))))) - 1.0

    b_c = 2 * 0.7 * math.sqrt(k * MASS_KG)
    hi = b_c
    while radius(hi) >= 0:
        hi *= 2
    b_min = brentq(radius, 1e-6, hi) if radius(1e-6) >= 0 else 0.0
    hi = max(hi, b_c)
    while _control_zeta(hi, k, t) < 0.7:
        hi *= 2
    b07 = brentq(lambda b: _control_zeta(b, k, t) - 0.7, b_min * 1.0001 + 1e-9, hi, xtol=1e-9)
    return b_min, b07


def main() -> int:
    x = np.linspace(0.005, 0.25, CHART_POINTS)
    fast_chart = _best(lambda: chart_family(x))
    gradients = GRADIENT_N_PER_M * np.array([0.5, 1.0, 2.0])
    subset = x[:: max(1, CHART_POINTS // 10)]
    t0 = time.perf_counter()
    for k in gradients:
        wc = math.sqrt(k / MASS_KG)
        for xi in subset:
            _control_design_point(float(k), float(xi * 2 * math.pi / wc))
    slow_each = (time.perf_counter() - t0) / (len(subset) * len(gradients))
    slow_chart = slow_each * CHART_POINTS * len(gradients)

    rng = np.random.default_rng(0)
    b = rng.uniform(120.0, 260.0, STEP_BATCH)
    t = rng.uniform(1 / 64, 1 / 24, STEP_BATCH)
    loop = Loop(MASS_KG, b, GRADIENT_N_PER_M, t)
    fast_steps = _best(lambda: estimate(step_response(loop, STEP_SAMPLES)), repeat=2)
    n_slow = 40
    t0 = time.perf_counter()
    for i in range(n_slow):
        sys_cl = _control_closed_loop(float(b[i]), GRADIENT_N_PER_M, float(t[i]))
        resp = control.forced_response(sys_cl, T=np.arange(STEP_SAMPLES) * t[i],
                                       U=np.ones(STEP_SAMPLES))
        float(np.max(resp.outputs))
    slow_steps = (time.perf_counter() - t0) / n_slow * STEP_BATCH

    print(f"chart family (Figs. 10-13, 3 gradients x {CHART_POINTS} points, zeta = 0.7):")
    print(f"  loader_rt.analysis      {fast_chart * 1e3:9.1f} ms")
    print(f"  python-control per point {slow_chart * 1e3:8.0f} ms  (c2d + feedback + damp + "
          f"brentq; measured on {len(subset) * len(gradients)} points, scaled)")
    print(f"  speed-up                {slow_chart / fast_chart:9.0f} x")
    print(f"{STEP_BATCH} step responses x {STEP_SAMPLES} samples (+ overshoot/zeta/omega_n):")
    print(f"  loader_rt.analysis      {fast_steps * 1e3:9.1f} ms")
    print(f"  python-control per point {slow_steps * 1e3:8.0f} ms  (c2d + feedback + "
          f"forced_response; measured on {n_slow} points, scaled)")
    print(f"  speed-up                {slow_steps / fast_steps:9.0f} x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
