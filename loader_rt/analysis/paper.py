"""The paper's parameters, Table I and the Fig. 10-13 chart families (brief sections 3-5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from loader_rt.analysis.design import Design, design
from loader_rt.analysis.loop import FloatArray, Loop, is_stable
from loader_rt.analysis.step import continuous_step_response, estimate, step_response

# US customary -> SI (brief section 3).
SLUG_KG = 14.593903
LBF_N = 4.4482216
FT_M = 0.3048
LB_PER_FT_N_PER_M = LBF_N / FT_M
LB_S_PER_FT_N_S_PER_M = LBF_N / FT_M
LB_PER_RAD_N_PER_RAD = LBF_N
RAD_PER_FT_RAD_PER_M = 1.0 / FT_M

MASS_KG = 1.042
GRADIENT_N_PER_M = 1751.26
GEARING_RAD_PER_M = 3.2808
C2_G_PER_RAD = 1.1
PERIODS_S = (1.0 / 32.0, 1.0 / 16.0)
TABLE_I_DAMPING_N_S_PER_M = (
    59.835, 68.445, 85.520, 102.595, 119.669, 136.890, 153.965, 171.040, 188.114, 205.189,
)
#: Spring gradients of Figs. 12 and 13, as multiples of the DMS gradient.
CHART_GRADIENT_FACTORS = (0.5, 1.0, 2.0)


@dataclass(frozen=True)
class TableOne:
    """Table I: peak normalised position (case I, no bob weight, ``b1 = 0``).

    ``continuous`` is the all-analog loop; ``recursive_32`` and
    ``recursive_16`` the sampled loop at ``T = 1/32`` and ``1/16`` s, ``nan``
    where the loop is unstable (judged by its eigenvalues, ``stable_*``).
    """

    damping_n_s_per_m: FloatArray
    continuous: FloatArray
    recursive_32: FloatArray
    recursive_16: FloatArray
    stable_32: Any
    stable_16: Any


def table_one(n_samples: int = 2000) -> TableOne:
    """Reproduce Table I with one vectorised recursion for all 20 cells."""
    b = np.asarray(TABLE_I_DAMPING_N_S_PER_M)
    periods = np.asarray(PERIODS_S)[:, None]
    loop = Loop(MASS_KG, b, GRADIENT_N_PER_M, periods)
    stable = is_stable(loop)
    peaks = estimate(step_response(loop, n_samples)).overshoot
    peaks = np.where(stable, peaks, np.nan)
    cont = Loop(MASS_KG, b, GRADIENT_N_PER_M, PERIODS_S[0])
    cont_peaks = estimate(continuous_step_response(cont, 16 * 200)).overshoot
    return TableOne(
        damping_n_s_per_m=b,
        continuous=cont_peaks,
        recursive_32=peaks[0],
        recursive_16=peaks[1],
        stable_32=stable[0],
        stable_16=stable[1],
    )


def chart_abscissa(n_points: int = 100, lo: float = 0.005, hi: float = 0.25) -> FloatArray:
    """The charts' nondimensional abscissa ``omega_c T / (2 pi)``."""
    out: FloatArray = np.linspace(lo, hi, n_points)
    return out


def chart_family(
    abscissa: Any = None,
    *,
    mass_kg: float = MASS_KG,
    gradient_n_per_m: float = GRADIENT_N_PER_M,
    factors: tuple[float, ...] = CHART_GRADIENT_FACTORS,
    zeta: float = 0.7,
    bob_weight_n_per_rad: float = 0.0,
    gearing_rad_per_m: float = 0.0,
    actuator_lag_s: float = 0.0,
) -> tuple[FloatArray, Design]:
    """Figs. 10-13 for the gradients ``factor * gradient_n_per_m``, one call.

    For each gradient the period is ``T = abscissa * 2 pi / omega_c``. Returns
    ``(gradients_n_per_m, design)`` with design arrays of shape
    ``(len(factors), len(abscissa))``.
    """
    x = chart_abscissa() if abscissa is None else np.asarray(abscissa, dtype=np.float64)
    gradients = gradient_n_per_m * np.asarray(factors, dtype=np.float64)[:, None]
    probe = Loop(mass_kg, 0.0, gradients, 1.0, bob_weight_n_per_rad=bob_weight_n_per_rad,
                 gearing_rad_per_m=gearing_rad_per_m, actuator_lag_s=actuator_lag_s)
    periods = x[None, :] * 2.0 * np.pi / probe.omega_c_rad_per_s
    loop = probe.replace(period_s=periods)
    return gradients[:, 0], design(loop, zeta)
