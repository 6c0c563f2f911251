"""The one mapping from a configured axis to the analysis model (brief sections 1-3).

Used by the stability guard, ``loader-rt analyze`` and the feel computer, so they
agree on what loop an :class:`~loader_rt.config.AxisConfig` is. A nonlinear spring
(``gradient_table``, which replaces ``K x`` in the feel computer) is modelled by its
*local* gradient ``dF/dx`` at the operating point (the centre by default): the
sampled loop's small-signal dynamics about that point. ``gradient_n_per_m`` is then
ignored, exactly as the feel computer ignores it.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence

from loader_rt.analysis.loop import Loop
from loader_rt.config import AxisConfig, Profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis


def table_force(xs: Sequence[float], fs: Sequence[float], x_m: float) -> float:
    """Piecewise-linear spring force of a table at ``x_m`` (end segments extrapolated)."""
    i = bisect.bisect_right(xs, x_m) - 1
    i = min(max(i, 0), len(xs) - 2)
    x0, x1 = xs[i], xs[i + 1]
    return fs[i] + (fs[i + 1] - fs[i]) * (x_m - x0) / (x1 - x0)


def table_gradient(xs: Sequence[float], fs: Sequence[float], x_m: float) -> float:
    """Local gradient ``dF/dx`` of a table at ``x_m``; at a break point the mean of the
    two adjacent segments (the symmetric derivative)."""
    n = len(xs)

    def slope(i: int) -> float:
        i = min(max(i, 0), n - 2)
        return (fs[i + 1] - fs[i]) / (xs[i + 1] - xs[i])

    j = bisect.bisect_left(xs, x_m)
    if j < n and xs[j] == x_m and 0 < j < n - 1:
        return 0.5 * (slope(j - 1) + slope(j))
    return slope(bisect.bisect_right(xs, x_m) - 1)


def table_gradients(xs: Sequence[float], fs: Sequence[float]) -> tuple[float, ...]:
    """Every local gradient a table can present: each segment's slope and the mean at
    each interior break point (sorted, distinct)."""
    slopes = [(fs[i + 1] - fs[i]) / (xs[i + 1] - xs[i]) for i in range(len(xs) - 1)]
    means = [0.5 * (a + b) for a, b in itertools.pairwise(slopes)]
    return tuple(sorted(set(slopes + means)))


def axis_gradients(axis: AxisConfig) -> tuple[float, ...]:
    """The local gradients ``axis`` presents over its travel (``(K,)`` without a table)."""
    if not axis.gradient_table:
        return (axis.gradient_n_per_m,)
    return table_gradients([p[0] for p in axis.gradient_table],
                           [p[1] for p in axis.gradient_table])


def local_gradient(axis: AxisConfig, position_m: float = 0.0) -> float:
    """The spring gradient of ``axis`` at ``position_m``: ``K`` or the table's ``dF/dx``."""
    if not axis.gradient_table:
        return axis.gradient_n_per_m
    xs = [p[0] for p in axis.gradient_table]
    fs = [p[1] for p in axis.gradient_table]
    return table_gradient(xs, fs, position_m)


def loop_of(axis: AxisConfig, period_s: float, *, position_m: float = 0.0,
            damping_n_s_per_m: float | None = None) -> Loop:
    """The sampled loop of ``axis`` at frame period ``period_s`` about ``position_m``.

    ``damping_n_s_per_m`` overrides the hardware damping (design studies).
    """
    return Loop(
        mass_kg=axis.mass_kg,
        damping_n_s_per_m=(axis.hardware_damping_n_s_per_m if damping_n_s_per_m is None
                           else damping_n_s_per_m),
        gradient_n_per_m=local_gradient(axis, position_m),
        period_s=period_s,
        software_damping_n_s_per_m=axis.software_damping_n_s_per_m,
        bob_weight_n_per_rad=axis.bob_weight_n_per_rad,
        gearing_rad_per_m=axis.gearing_rad_per_m,
        actuator_lag_s=axis.actuator_lag_s,
    )


def pitch_or_first(profile: Profile) -> AxisConfig:
    """The profile's pitch axis, else its first axis (what ``analyze`` studies)."""
    try:
        return profile.axis(Axis.PITCH)
    except ConfigError:
        return profile.axes[0]
