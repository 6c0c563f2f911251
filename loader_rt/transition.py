"""How fast a transition may move the force at the stick: one rule for both sides of the bus.

A transition is any change of the law the loader renders that is not the law's own
response to the stick: engaging (the first time, after a recovery, after a mode
switch), going to the safe law, a latch, a disengage. Each one starts from the force
being rendered (no step) and reaches the new law at a bounded rate:

- the force at the stick changes at most ``max_force_rate_n_per_s``;
- where the new law is a spring of gradient ``K``, the difference is carried by the
  spring's centre, which travels at most ``centring_speed_m_per_s``: so the force
  changes at most ``K * centring_speed`` as well, and a stick held or released follows
  the centre no faster than that speed.

The feel computer's take-over (``loader_rt.runtime.loop``) removes its offset at
:func:`transition_rate_n_per_s` (a linear ramp); the loader's blends
(``loader_rt.plant.supervisor``) are smoothsteps, whose steepest slope is 1.5 times
the mean, so they last :func:`smoothstep_s`. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math

SMOOTHSTEP_PEAK_SLOPE = 1.5
"""The steepest slope of ``3u^2 - 2u^3`` on ``[0, 1]`` (at ``u = 1/2``)."""
SOFT_SPRING_FLOOR = 0.1
"""The rate never falls below this fraction of the force-rate bound: a spring so soft
that ``K * speed`` is below it barely holds the stick (its centre would travel metres),
and the force rate is then the bound that matters (a denormal ``K`` would give 0)."""


def transition_rate_n_per_s(gradient_n_per_m: float, max_force_rate_n_per_s: float,
                            centring_speed_m_per_s: float) -> float:
    """The force rate a transition into a law of gradient ``gradient_n_per_m`` may use.

    ``min(max_force_rate, K * centring_speed)`` for a spring (``K > 0``), else the
    force-rate bound alone (a force law has no centre to travel); never below
    :data:`SOFT_SPRING_FLOOR` of the force-rate bound.
    """
    rate = max_force_rate_n_per_s
    if gradient_n_per_m > 0.0 and math.isfinite(gradient_n_per_m):
        rate = min(rate, gradient_n_per_m * centring_speed_m_per_s)
    return max(rate, SOFT_SPRING_FLOOR * max_force_rate_n_per_s)


def smoothstep_s(offset_n: float, rate_n_per_s: float, min_s: float) -> float:
    """How long a smoothstep blend of ``offset_n`` must last to stay within ``rate_n_per_s``
    at its steepest (at least ``min_s``)."""
    if not math.isfinite(offset_n) or rate_n_per_s <= 0.0:
        return min_s
    return max(min_s, SMOOTHSTEP_PEAK_SLOPE * abs(offset_n) / rate_n_per_s)


def ramp_step_n(offset_n: float, rate_n_per_s: float, dt_s: float) -> float:
    """``offset_n`` moved towards 0 by at most ``rate_n_per_s * dt_s`` (a linear ramp)."""
    step = rate_n_per_s * dt_s
    if abs(offset_n) <= step:
        return 0.0
    return offset_n - step if offset_n > 0.0 else offset_n + step


__all__ = ["SMOOTHSTEP_PEAK_SLOPE", "ramp_step_n", "smoothstep_s", "transition_rate_n_per_s"]
