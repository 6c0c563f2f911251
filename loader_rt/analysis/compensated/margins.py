"""Mismatch margins of a compensated design: how far the loader's mass and hardware
damping may differ from the model, and how far a fade gain may go, with the designed
pair followed by continuation."""

from __future__ import annotations

import math
from dataclasses import dataclass

from loader_rt.analysis.compensated.law import CompensatedDesign
from loader_rt.analysis.compensated.poles import stick_mode, target_s

#: ``omega_n / omega_c`` that the mismatch margins must keep.
MARGIN_FREQUENCY_RATIO = 0.9


@dataclass(frozen=True)
class Margins:
    """Mismatch range (factors on the modelled value) that keeps the loop stable
    (``stable_*``) and also ``omega_n / omega_c >= 0.9`` (``ratio_*``) for the designed
    pair followed by continuation, with ``omega_c`` that of the all-analog stick with
    the *true* mass (a heavier stick is slower even when all-analog)."""

    mass_stable: tuple[float, float]
    mass_ratio: tuple[float, float]
    damping_stable: tuple[float, float]
    damping_ratio: tuple[float, float]
    fade_gain_stable_from: float
    """Smallest fade gain ``g`` such that every gain in ``[g, 1]`` is stable."""


_GRID = 60
_REFINE = 14


def _scan(des: CompensatedDesign, kind: str, limit: float, need_ratio: bool) -> float:
    """Factor (from 1 towards ``limit``) where the criterion first fails, following the
    designed pair along a geometric (mass) or linear (damping, gain) grid."""
    def at(f: float, near: complex) -> tuple[bool, complex]:
        if kind == "mass":
            mode = stick_mode(des, mass_kg=des.mass_kg * f, near_s=near)
            wc = math.sqrt(des.k_effective_n_per_m / (des.mass_kg * f))
        elif kind == "damping":
            mode = stick_mode(des, damping_n_s_per_m=des.hardware_damping_n_s_per_m * f,
                              near_s=near)
            wc = des.omega_c_rad_per_s
        else:
            mode = stick_mode(des, gain=f, near_s=near)
            wc = des.omega_c_rad_per_s
        ok = mode.spectral_radius < 1.0
        if need_ratio:
            ok = ok and mode.omega_n_rad_per_s / wc >= MARGIN_FREQUENCY_RATIO
        return ok, mode.pole_s

    def grid(i: int) -> float:
        if kind == "mass":
            return float(limit ** (i / _GRID))
        return 1.0 + (limit - 1.0) * i / _GRID

    near = target_s(des)
    ok, near = at(1.0, near)
    if not ok:
        return math.nan
    good = 1.0
    for i in range(1, _GRID + 1):
        f = grid(i)
        ok, pole = at(f, near)
        if not ok:
            bad = f
            break
        good, near = f, pole
    else:
        return limit
    for _ in range(_REFINE):
        mid = 0.5 * (good + bad)
        ok, pole = at(mid, near)
        if ok:
            good, near = mid, pole
        else:
            bad = mid
    return good


def margins(des: CompensatedDesign) -> Margins:
    """Mass and hardware-damping mismatch margins and the fade-gain range."""
    return Margins(
        mass_stable=(_scan(des, "mass", 0.25, False), _scan(des, "mass", 4.0, False)),
        mass_ratio=(_scan(des, "mass", 0.25, True), _scan(des, "mass", 4.0, True)),
        damping_stable=(_scan(des, "damping", 0.0, False), _scan(des, "damping", 5.0, False)),
        damping_ratio=(_scan(des, "damping", 0.0, True), _scan(des, "damping", 5.0, True)),
        fade_gain_stable_from=_scan(des, "gain", 0.0, False),
    )

