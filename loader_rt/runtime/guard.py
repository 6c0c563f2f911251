"""The stability guard: predict the sampled loop before engaging legacy mode.

Legacy force commands put the spring, software damping and bob weight inside
the sampled loop (one frame of delay, zero-order hold). The analysis toolkit
predicts that loop from the closed-loop eigenvalues; an unstable prediction
is refused before anything engages, naming the smallest stable hardware
damping and the damping that gives zeta = 0.7.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from loader_rt.analysis import Loop, is_stable, sampled_damping, sampled_stick_mode
from loader_rt.analysis import model as _model
from loader_rt.analysis import stable_min_damping as _stable_min_damping
from loader_rt.analysis.compensated import AxisDesigns, CompensatedDesign, design_axis
from loader_rt.analysis.numeric import finite_or_none
from loader_rt.config import AxisConfig, Profile
from loader_rt.errors import AnalysisError, StabilityError
from loader_rt.messages import Axis

LOW_ZETA = 0.3


@dataclass(frozen=True)
class Prediction:
    """The analysis toolkit's prediction for one axis in legacy mode."""

    axis: str
    stable: bool
    zeta: float | None
    omega_n_rad_per_s: float | None
    stable_min_damping_n_s_per_m: float | None
    damping_for_zeta_n_s_per_m: float | None
    target_zeta: float


def loop_of(axis: AxisConfig, period_s: float) -> Loop:
    """The analysis model of ``axis`` (:func:`loader_rt.analysis.model.loop_of`: a
    nonlinear spring by its local gradient at the centre)."""
    return _model.loop_of(axis, period_s)


def predict(axis: AxisConfig, period_s: float) -> Prediction:
    """Stability and damping of the sampled legacy loop of ``axis``."""
    loop = loop_of(axis, period_s)
    stable = bool(np.asarray(is_stable(loop)))
    mode = sampled_stick_mode(loop)
    try:
        b_zeta = finite_or_none(sampled_damping(loop, axis.zeta))
    except AnalysisError:
        b_zeta = None
    try:
        b_min = finite_or_none(_stable_min_damping(loop))
    except AnalysisError:
        b_min = None
    return Prediction(
        axis=axis.axis.label,
        stable=stable,
        zeta=finite_or_none(mode.zeta) if stable else None,
        omega_n_rad_per_s=finite_or_none(mode.omega_n_rad_per_s) if stable else None,
        stable_min_damping_n_s_per_m=b_min,
        damping_for_zeta_n_s_per_m=b_zeta,
        target_zeta=axis.zeta,
    )


def check_legacy(profile: Profile, *, allow_unstable: bool = False) -> list[str]:
    """Refuse an unstable legacy configuration; return warnings for low damping."""
    warnings: list[str] = []
    for axis in profile.axes:
        p = predict(axis, profile.period_s)
        if not p.stable:
            b_min = f"{p.stable_min_damping_n_s_per_m:.1f}" if p.stable_min_damping_n_s_per_m else "?"
            b_z = f"{p.damping_for_zeta_n_s_per_m:.1f}" if p.damping_for_zeta_n_s_per_m else "?"
            text = (
                f"axis {p.axis}: legacy mode is predicted UNSTABLE at T = {profile.period_s:g} s "
                f"with hardware damping {axis.hardware_damping_n_s_per_m:g} N s/m; "
                f"needs > {b_min} N s/m to be stable, {b_z} N s/m for zeta = {p.target_zeta:g} "
                "(or use --mode gradient; --allow-unstable to run anyway)"
            )
            if not allow_unstable:
                raise StabilityError(text)
            warnings.append(text)
        elif p.zeta is not None and p.zeta < LOW_ZETA:
            warnings.append(
                f"axis {p.axis}: predicted zeta {p.zeta:.2f} is low in legacy mode "
                f"({p.damping_for_zeta_n_s_per_m or float('nan'):.1f} N s/m gives zeta = "
                f"{p.target_zeta:g})"
            )
    return warnings


def compensated_designs(profile: Profile) -> dict[Axis, AxisDesigns]:
    """Design the compensated law of every axis at the centre and at every other local
    gradient its spring presents (:func:`loader_rt.analysis.compensated.design_axis`);
    ``StabilityError`` (one line, naming the axis, the gradient and the cause) when any
    design is refused. Made once at start-up: the feel loop's law tables are built from
    these designs (``FeelLoop(..., compensated_designs=...)``)."""
    return {axis.axis: design_axis(axis, profile.period_s) for axis in profile.axes}


def check_compensated(profile: Profile) -> list[CompensatedDesign]:
    """:func:`compensated_designs`' centre designs, one per axis in profile order."""
    return [d.centre for d in compensated_designs(profile).values()]


def check_schedules(profile: Profile, flight: Any, *, allow_unstable: bool = False) -> list[str]:
    """:func:`check_legacy` at every gradient a flight model's q-feel schedule can reach
    (``loader_rt.feel.schedule.schedule_points``): a schedule point that would make the
    sampled loop unstable is refused before anything engages, naming the point."""
    from loader_rt.feel.schedule import schedule_points

    warnings: list[str] = []
    for axis in profile.axes:
        mapping = flight.mapping(axis.axis)
        if mapping is None or mapping.schedule is None:
            continue
        for point in schedule_points(mapping.schedule):
            at = dataclasses.replace(axis, gradient_n_per_m=point.gradient_n_per_m)
            one = dataclasses.replace(profile, axes=(at,))
            try:
                warnings += check_legacy(one, allow_unstable=allow_unstable)
            except StabilityError as err:
                raise StabilityError(f"q-feel schedule point K = {point.gradient_n_per_m:g} N/m "
                                     f"of axis {axis.axis.label}: {err}") from None
    return warnings
