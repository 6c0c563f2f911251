"""The hardware of one loaded axis and its physical rules, each written once.

Pure (no I/O): :class:`PlantParams` (brief section 7) and the rules every
integration path, closed form and fast path of the plant calls:

- :func:`stop_force` / :func:`stop_regime`: the electrical end stops, a stiff spring
  beyond ``+/- travel_m`` (the force, and its linear form ``k_stop x + f_stop`` for the
  exact discretisation);
- :func:`clamp`: the law force limited to ``force_limit_n``;
- :func:`limit_law`: the slew limit, then the clamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from loader_rt.config import AxisConfig, LoaderConfig

__all__ = ["PlantParams", "clamp", "limit_law", "stop_force", "stop_regime"]


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Hardware of one loaded axis (``AxisConfig`` + ``LoaderConfig``, brief section 7)."""

    mass_kg: float
    hardware_damping_n_s_per_m: float
    inner_step_s: float = 1e-4
    """Inner servo-loop step ``1 / inner_rate_hz``."""
    ideal_continuous: bool = False
    travel_m: float = math.inf
    stop_gradient_n_per_m: float = 0.0
    friction_n: float = 0.0
    breakout_n: float = 0.0
    dead_band_m: float = 0.0
    force_limit_n: float = math.inf
    slew_limit_n_per_s: float = math.inf

    @classmethod
    def from_config(cls, axis: AxisConfig, loader: LoaderConfig) -> PlantParams:
        """Parameters of ``axis`` on the loader ``loader``."""
        return cls(
            mass_kg=axis.mass_kg,
            hardware_damping_n_s_per_m=axis.hardware_damping_n_s_per_m,
            inner_step_s=1.0 / loader.inner_rate_hz,
            ideal_continuous=loader.ideal_continuous,
            travel_m=axis.travel_m,
            stop_gradient_n_per_m=axis.stop_gradient_n_per_m,
            friction_n=axis.friction_n,
            breakout_n=axis.breakout_n,
            dead_band_m=axis.dead_band_m,
            force_limit_n=axis.force_limit_n,
            slew_limit_n_per_s=axis.slew_limit_n_per_s,
        )

    @property
    def static_friction_n(self) -> float:
        """Force a stuck stick holds: the breakout, or the Coulomb friction if none."""
        return self.breakout_n if self.breakout_n > 0 else self.friction_n

    @property
    def friction_on(self) -> bool:
        """Coulomb friction or a static breakout acts on the stick."""
        return self.friction_n > 0.0 or self.breakout_n > 0.0


def stop_force(params: PlantParams, x_m: float) -> float:
    """Electrical end-stop force at ``x_m``: a stiff spring beyond ``+/- travel_m``, zero
    inside (the one definition of the end stops)."""
    travel = params.travel_m
    if x_m > travel:
        return params.stop_gradient_n_per_m * (x_m - travel)
    if x_m < -travel:
        return params.stop_gradient_n_per_m * (x_m + travel)
    return 0.0


def stop_regime(params: PlantParams, x_m: float) -> tuple[float, float]:
    """``(k_stop, f_stop)`` with :func:`stop_force` ``= k_stop x + f_stop`` in the regime
    of ``x_m`` (the linear form the exact discretisation takes)."""
    force = stop_force(params, x_m)
    if force == 0.0:
        return 0.0, 0.0
    ks = params.stop_gradient_n_per_m
    return ks, -ks * params.travel_m if force > 0.0 else ks * params.travel_m


def clamp(force_n: float, limit_n: float) -> float:
    """``force_n`` limited to ``+/- limit_n`` (the loader's law force limit)."""
    return limit_n if force_n > limit_n else -limit_n if force_n < -limit_n else force_n


def limit_law(params: PlantParams, target_n: float, previous_n: float, step_s: float) -> float:
    """The law force the servo outputs for ``target_n``: at most ``slew_limit_n_per_s``
    away from ``previous_n`` over ``step_s``, then :func:`clamp` ed."""
    d = target_n - previous_n
    max_d = params.slew_limit_n_per_s * step_s
    if d > max_d:
        target_n = previous_n + max_d
    elif d < -max_d:
        target_n = previous_n - max_d
    return clamp(target_n, params.force_limit_n)
