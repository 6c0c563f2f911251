"""The compensated law's gains and the closed loop they make: a design
(:class:`CompensatedDesign`), its polynomials and the characteristic polynomial
(see the package docstring for the structure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from loader_rt.analysis.compensated.plant import Plant, plant_polynomials
from loader_rt.analysis.compensated.polynomials import add, mul
from loader_rt.analysis.loop import FloatArray

#: Default robustness conditions (see :func:`design_compensated`).
DEFAULT_ROBUST: tuple[str, ...] = ("mass",)
#: Smallest accepted distance of every closed-loop pole from the unit circle.
DEFAULT_MIN_MARGIN = 0.05


def split_gains(theta: FloatArray, order: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(den, nx, nv)`` ascending coefficients from ``theta = (alpha, beta, e)``."""
    alpha, beta, e = theta[:order], theta[order], theta[order + 1:]
    den = np.concatenate([e[::-1], [1.0]])
    nx = alpha[::-1].copy()
    nv = np.zeros(order)
    nv[order - 1] = beta
    return den, nx, nv


def characteristic(theta: FloatArray, order: int, plant: Plant, gain: float = 1.0) -> FloatArray:
    """Closed-loop characteristic polynomial (ascending) for gains ``theta``.

    ``gain`` scales the applied force while ``q`` records it (a fade): the
    denominator's history terms and the numerators are scaled together.
    """
    den, nx, nv = split_gains(theta, order)
    den_g = den * gain
    den_g[-1] = 1.0
    return add(
        mul(den_g, plant.lag, plant.d),
        gain * mul(add(mul(nx, plant.lag), plant.bob * den), plant.nx),
        gain * mul(nv, plant.lag, plant.nv),
    )



def target_pole_s(mass_kg: float, gradient_n_per_m: float, zeta: float) -> complex:
    """The continuous stick pole ``omega_c (-zeta + j sqrt(1 - zeta^2))`` (upper half).

    For ``zeta >= 1`` the slower real pole of ``m s^2 + 2 zeta omega_c m s + K``.
    """
    wc = math.sqrt(gradient_n_per_m / mass_kg)
    if zeta < 1.0:
        return complex(-zeta * wc, wc * math.sqrt(1.0 - zeta * zeta))
    return complex(-wc * (zeta - math.sqrt(zeta * zeta - 1.0)), 0.0)


@dataclass(frozen=True)
class CompensatedDesign:
    """A compensated-mode design for one operating point (scalars).

    ``alpha``, ``beta``, ``e`` are the gains of the law (module docstring);
    ``gradient_n_per_m`` the gradient the compensator renders statically (``K``, or
    ``K + K1 K2`` when the bob weight is folded in: no actuator lag).
    """

    order: int
    alpha: tuple[float, ...]
    beta: float
    e: tuple[float, ...]
    gradient_n_per_m: float
    k_effective_n_per_m: float
    mass_kg: float
    hardware_damping_n_s_per_m: float
    period_s: float
    zeta: float
    bob_weight_n_per_rad: float
    gearing_rad_per_m: float
    actuator_lag_s: float
    target_pole_z: complex
    robust: tuple[str, ...]
    sample_delay_s: float = 0.0
    """Age of the state sample at the frame instant (see :func:`plant_polynomials`)."""

    @property
    def omega_c_rad_per_s(self) -> float:
        """``sqrt((K + K1 K2) / m)``."""
        return math.sqrt(self.k_effective_n_per_m / self.mass_kg)

    @property
    def theta(self) -> FloatArray:
        """All gains as one vector ``(alpha, beta, e)``."""
        return np.array([*self.alpha, self.beta, *self.e])

    @property
    def b_continuous_n_s_per_m(self) -> float:
        """``2 zeta sqrt((K + K1 K2) m)``: the all-analog loop's damping for ``zeta``."""
        return 2.0 * self.zeta * math.sqrt(self.k_effective_n_per_m * self.mass_kg)

    def plant(self, mass_kg: float | None = None,
              damping_n_s_per_m: float | None = None) -> Plant:
        """The loop's plant, by default the modelled one, else a mismatched one."""
        return plant_polynomials(
            self.mass_kg if mass_kg is None else mass_kg,
            self.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m,
            self.period_s, self.bob_weight_n_per_rad, self.gearing_rad_per_m,
            self.actuator_lag_s, self.sample_delay_s)


def default_order(robust: tuple[str, ...], sample_delay_s: float = 0.0) -> int:
    """Order for ``R = len(robust)`` sensitivity conditions: ``3 + 2 R`` conditions plus
    ``d`` poles at 0 equal the ``2 d + 1`` gains, so ``d = 2 + 2 R`` (one more with a sample
    age, whose extra ``z^-1`` adds a pole to place).

    (Placing the lag pole too, at 0 or at the all-analog loop's real pole, with one more
    order, was tried: it makes the law strongly unstable on its own and shrinks every
    margin to a few per cent, so the lag pole is left free.)"""
    return 2 + 2 * len(robust) + (1 if sample_delay_s > 0 else 0)


