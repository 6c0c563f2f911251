"""Feel schedules: spring gradient (and breakout, damping) over flight condition.

A real aircraft's artificial feel stiffens with dynamic pressure ("q-feel"):
the bellows of a q-feel unit see the pitot pressure. A :class:`FeelSchedule`
is a table of feel values over one flight variable, dynamic pressure
``dynamic_pressure_pa`` or calibrated airspeed ``calibrated_airspeed_m_per_s``,
interpolated linearly every frame and held at the end values outside the
table (a feel unit has stops; extrapolating a stiffness is never safe).

The gradient replaces the profile's spring gradient ``K`` (brief section 1);
in gradient mode it is what the loader renders (section 6). Because the
interpolation is piecewise linear and clamped, every value a schedule can
produce lies between its smallest and largest table value:
:func:`gradient_range` (and :func:`schedule_points`) give what the stability
guard must check before anything engages in legacy mode.

Pure: no I/O, no clock.
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass

from loader_rt.errors import ConfigError

VARIABLES = ("dynamic_pressure_pa", "calibrated_airspeed_m_per_s")
"""Flight variables a schedule may be indexed by (attribute names of the flight state)."""


@dataclass(frozen=True, slots=True)
class ScheduledFeel:
    """The feel values a schedule gives at one flight condition."""

    gradient_n_per_m: float
    breakout_n: float | None = None
    """``None`` when the schedule leaves breakout to the profile."""
    damping_n_s_per_m: float | None = None
    """``None`` when the schedule leaves damping to the profile."""


@dataclass(frozen=True, slots=True)
class FeelSchedule:
    """A validated feel table over one flight variable (build it with :func:`make_schedule`)."""

    variable: str
    at: tuple[float, ...]
    """Break points of the variable, strictly increasing."""
    gradient_n_per_m: tuple[float, ...]
    breakout_n: tuple[float, ...] = ()
    """Empty, or one value per break point."""
    damping_n_s_per_m: tuple[float, ...] = ()
    """Empty, or one value per break point."""


def _check_column(where: str, name: str, values: tuple[float, ...], n: int) -> None:
    if len(values) != n:
        raise ConfigError(f"{where}.{name} needs {n} values (one per break point), got {len(values)}")
    for v in values:
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{where}.{name} values must be finite and non-negative, got {v!r}")


def make_schedule(
    variable: str,
    at: tuple[float, ...],
    gradient_n_per_m: tuple[float, ...],
    *,
    breakout_n: tuple[float, ...] = (),
    damping_n_s_per_m: tuple[float, ...] = (),
    where: str = "schedule",
) -> FeelSchedule:
    """A validated :class:`FeelSchedule`; ``ConfigError`` naming the key otherwise."""
    if variable not in VARIABLES:
        raise ConfigError(f"{where}.over must be one of {', '.join(VARIABLES)}, got {variable!r}")
    if len(at) < 2:
        raise ConfigError(f"{where}.at needs at least two break points")
    if not all(math.isfinite(a) for a in at) or any(b <= a for a, b in itertools.pairwise(at)):
        raise ConfigError(f"{where}.at must be finite and strictly increasing")
    if at[0] < 0:
        raise ConfigError(f"{where}.at must be non-negative (a pressure or a speed)")
    _check_column(where, "gradient_n_per_m", gradient_n_per_m, len(at))
    if breakout_n:
        _check_column(where, "breakout_n", breakout_n, len(at))
    if damping_n_s_per_m:
        _check_column(where, "damping_n_s_per_m", damping_n_s_per_m, len(at))
    return FeelSchedule(variable, at, gradient_n_per_m, breakout_n, damping_n_s_per_m)


def _interp(xs: tuple[float, ...], ys: tuple[float, ...], x: float) -> float:
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    x0, x1 = xs[i], xs[i + 1]
    return ys[i] + (ys[i + 1] - ys[i]) * (x - x0) / (x1 - x0)


def evaluate(schedule: FeelSchedule, value: float) -> ScheduledFeel:
    """Feel at ``value`` of the schedule's variable (linear, clamped at the ends).

    A non-finite ``value`` (a corrupt flight state) gives the first table row,
    the softest low-speed feel by convention, never NaN.
    """
    x = value if math.isfinite(value) else schedule.at[0]
    return ScheduledFeel(
        gradient_n_per_m=_interp(schedule.at, schedule.gradient_n_per_m, x),
        breakout_n=_interp(schedule.at, schedule.breakout_n, x) if schedule.breakout_n else None,
        damping_n_s_per_m=(
            _interp(schedule.at, schedule.damping_n_s_per_m, x)
            if schedule.damping_n_s_per_m else None
        ),
    )


def gradient_range(schedule: FeelSchedule) -> tuple[float, float]:
    """``(smallest, largest)`` gradient the schedule can produce at any condition.

    Exact because interpolation is piecewise linear and clamped: the extremes
    are table values.
    """
    return min(schedule.gradient_n_per_m), max(schedule.gradient_n_per_m)


def schedule_points(schedule: FeelSchedule) -> tuple[ScheduledFeel, ...]:
    """The feel at every break point: the corners a stability check must cover
    (every produced feel is a convex combination of two neighbouring points)."""
    return tuple(evaluate(schedule, a) for a in schedule.at)
