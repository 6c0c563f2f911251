"""Everything ``analyze design --mode compensated`` reports about one design, JSON-ready."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from loader_rt.analysis.compensated.law import CompensatedDesign
from loader_rt.analysis.compensated.margins import margins
from loader_rt.analysis.compensated.poles import closed_loop_poles, stick_mode
from loader_rt.analysis.compensated.response import continuous_reference, frequency_response
from loader_rt.analysis.design import PILOT_FREQUENCY_HZ, continuous_frequency_response


def summary(des: CompensatedDesign, *, frequency_hz: float = PILOT_FREQUENCY_HZ,
            with_margins: bool = True) -> dict[str, Any]:
    """Everything ``analyze design --mode compensated`` reports, JSON-ready."""
    poles = closed_loop_poles(des)
    mode = stick_mode(des)
    wc = des.omega_c_rad_per_s
    ref = continuous_reference(des)
    xs = complex(frequency_response(des, frequency_hz))
    xc = complex(continuous_frequency_response(ref, frequency_hz))
    out: dict[str, Any] = {
        "mode": "compensated",
        "order": des.order,
        "gains": {"alpha": list(des.alpha), "beta": des.beta, "e": list(des.e)},
        "gradient_rendered_n_per_m": des.gradient_n_per_m,
        "hardware_damping_n_s_per_m": des.hardware_damping_n_s_per_m,
        "b_continuous": des.b_continuous_n_s_per_m,
        "damping_ratio": des.hardware_damping_n_s_per_m / des.b_continuous_n_s_per_m,
        "omega_c": wc,
        "omega_n": mode.omega_n_rad_per_s,
        "zeta_poles": mode.zeta,
        "frequency_ratio": mode.omega_n_rad_per_s / wc,
        "spectral_radius": mode.spectral_radius,
        "poles": [{"re": float(p.real), "im": float(p.imag), "abs": float(abs(p))}
                  for p in poles],
        "target_pole": {"re": des.target_pole_z.real, "im": des.target_pole_z.imag,
                        "abs": abs(des.target_pole_z)},
        "phase_lag_deg_1hz": float(np.degrees(np.angle(xc / xs))),
        "stiffness_error_1hz": abs(xc) / abs(xs) - 1.0,
        "omega_c_t_over_2pi": wc * des.period_s / (2 * math.pi),
        "period_s": des.period_s,
        "sample_delay_s": des.sample_delay_s,
        "mass_kg": des.mass_kg,
    }
    if with_margins:
        mg = margins(des)
        out["margins"] = {
            "mass_factor_stable": list(mg.mass_stable),
            "mass_factor_ratio_0.9": list(mg.mass_ratio),
            "damping_factor_stable": list(mg.damping_stable),
            "damping_factor_ratio_0.9": list(mg.damping_ratio),
            "fade_gain_stable_from": mg.fade_gain_stable_from,
        }
    return out
