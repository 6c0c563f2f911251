"""Legacy vs compensated vs gradient mode at two frame rates (the README table of issue 12).

    python tools/compensated_table.py

Paper stick (m = 1.042 kg, K = 1751.26 N/m) and the F-5E bob weight with 0.05 s actuator
lag, zeta = 0.7, T = 1/64 s and 1/32 s. Legacy: hardware damping for zeta = 0.7 of the
sampled loop (Fig. 10) and the resulting frequency (Fig. 11). Compensated: the smallest
hardware damping >= b_c whose law is stable on its own (|z| <= 0.9), poles, mass margins.
Gradient: the loader renders K x + b x' itself (brief section 6): the all-analog loop at
b_c (its lag pole makes the F-5E pair differ slightly from omega_c, zeta = 0.7).
"""

from __future__ import annotations

import math

import numpy as np

from loader_rt.analysis import (
    Loop,
    compensated,
    continuous_step_response,
    continuous_stick_mode,
    design,
    estimate,
    step_response,
)
from loader_rt.analysis.charts import required_damping_factor

M, K = 1.042, 1751.26
F5E = {"bob_weight_n_per_rad": 44.48 * 1.1, "gearing_rad_per_m": 3.2808, "actuator_lag_s": 0.05}


def main() -> int:
    print("| stick | T [s] | wcT/2pi | mode | b_hw / b_c | omega_n / omega_c | zeta | "
          "step peak | 1 Hz phase lag [deg] | mass range for omega_n >= 0.9 omega_c |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, cfg in (("paper", {}), ("F-5E", F5E)):
        for t in (1 / 64, 1 / 32):
            loop = Loop(M, 0.0, K, t, **cfg)
            x = float(loop.omega_c_rad_per_s) * t / (2 * math.pi)
            with np.errstate(all="ignore"):
                d = design(loop, 0.7)
            b_s = float(d.b_sampled_n_s_per_m)
            peak = float(estimate(step_response(loop.replace(damping_n_s_per_m=b_s), 600)
                                  ).overshoot)
            print(f"| {name} | 1/{round(1 / t)} | {x:.3f} | legacy | {float(d.damping_ratio):.2f} | "
                  f"{float(d.frequency_ratio):.3f} | 0.700 | {peak:.3f} | "
                  f"{float(d.phase_lag_deg):.2f} | - |")
            f = required_damping_factor(loop)
            b = f * float(d.b_continuous_n_s_per_m)
            des = compensated.design_compensated(loop.replace(damping_n_s_per_m=b))
            s = compensated.summary(des)
            mg = s["margins"]["mass_factor_ratio_0.9"]
            peak_c = float(np.max(compensated.step_response(des, 600)))
            print(f"| {name} | 1/{round(1 / t)} | {x:.3f} | compensated | {f:.2f} | "
                  f"{s['frequency_ratio']:.3f} | {s['zeta_poles']:.3f} | {peak_c:.3f} | "
                  f"{s['phase_lag_deg_1hz']:.2f} | {mg[0]:.2f} .. {mg[1]:.2f} |")
            cont = loop.replace(damping_n_s_per_m=float(d.b_continuous_n_s_per_m))
            cm = continuous_stick_mode(cont)
            cpeak = float(estimate(continuous_step_response(cont, 4000, time_step_s=1e-3)
                                   ).overshoot)
            wc = float(loop.omega_c_rad_per_s)
            print(f"| {name} | 1/{round(1 / t)} | {x:.3f} | gradient (all-analog) | 1.00 | "
                  f"{float(cm.omega_n_rad_per_s) / wc:.3f} | {float(cm.zeta):.3f} | {cpeak:.3f} | "
                  "0 | all |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
