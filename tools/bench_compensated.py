"""Per-frame cost of the compensated law against the legacy feel step, and the
design time per gradient change (issue 12).

    python tools/bench_compensated.py

Both laws run in the same process on the same sampled (x, v) sequence; the figure
that matters is the ratio. Design time is measured for the order-4 design (one
call of ``design_law``) and for a ``LawTable`` lookup.
"""

from __future__ import annotations

import dataclasses
import math
import time

from loader_rt.config import load_profile
from loader_rt.feel import compensated as comp
from loader_rt.feel.computer import FeelParams, FeelState, step
from loader_rt.messages import Axis

FRAMES = 50_000


def _best(fn, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    axis = load_profile("f5e-pitch").axis(Axis.PITCH)
    k_eff = axis.gradient_n_per_m + axis.bob_weight_n_per_rad * axis.gearing_rad_per_m
    axis = dataclasses.replace(axis, hardware_damping_n_s_per_m=4 * 0.7 * math.sqrt(
        k_eff * axis.mass_kg))
    p = FeelParams.from_axis(axis, 1 / 32)
    law = comp.design_law(p)
    xs = [0.05 * math.sin(0.01 * k) for k in range(FRAMES)]
    vs = [0.05 * 0.32 * math.cos(0.01 * k) for k in range(FRAMES)]

    def legacy() -> None:
        st = FeelState()
        for x, v in zip(xs, vs, strict=True):
            st, _ = step(p, st, x, v)

    def compensated() -> None:
        st = comp.seed(law, p, 0.0, 0.0)
        applied = 0.0
        for x, v in zip(xs, vs, strict=True):
            st, out = comp.step(law, p, st, x, v, applied)
            applied = out.force_n

    t_leg = _best(legacy) / FRAMES
    t_comp = _best(compensated) / FRAMES
    t_design = _best(lambda: [comp.design_law(p, gradient_n_per_m=1751.26 + i)
                              for i in range(20)], repeat=3) / 20
    table = comp.LawTable(p, [1650.0 + 25.0 * i for i in range(9)])
    t_lookup = _best(lambda: [table.law(1650.0 + 0.02 * i) for i in range(10_000)]) / 10_000
    print(f"per frame ({FRAMES} frames, F-5E pitch, T = 1/32 s):")
    print(f"  legacy feel step      {t_leg * 1e6:8.2f} us")
    print(f"  compensated law       {t_comp * 1e6:8.2f} us   ratio {t_comp / t_leg:5.2f} x legacy")
    print("per gradient change:")
    print(f"  design_law (order 4)  {t_design * 1e3:8.2f} ms   = {t_design / t_leg:8.0f} legacy frames"
          f", {t_design / (1 / 32) * 100:.1f} % of a 1/32 s frame")
    print(f"  LawTable lookup       {t_lookup * 1e6:8.2f} us   (9 designs precomputed at start-up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
