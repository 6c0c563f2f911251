"""The compensated designs one configured axis needs, made once at start-up: one per
local gradient its spring presents over its travel (``K`` without a table), on the one
AxisConfig -> model mapping (:func:`loader_rt.analysis.model.loop_of`). The stability
guard refuses a profile with them and the feel computer's law table renders them, so
both see the same designs."""

from __future__ import annotations

from dataclasses import dataclass

from loader_rt.analysis.compensated.design import design_compensated
from loader_rt.analysis.compensated.law import DEFAULT_MIN_MARGIN, DEFAULT_ROBUST, CompensatedDesign
from loader_rt.analysis.model import axis_gradients, loop_of
from loader_rt.config import AxisConfig
from loader_rt.errors import AnalysisError, StabilityError


@dataclass(frozen=True)
class AxisDesigns:
    """The designs of one axis: ``centre`` at the spring's centre gradient, and one per
    gradient in ``gradients_n_per_m`` (sorted, the spring's local gradients: the law
    table's)."""

    centre: CompensatedDesign
    gradients_n_per_m: tuple[float, ...]
    designs: tuple[CompensatedDesign, ...]
    """``designs[i]`` is made for ``gradients_n_per_m[i]``."""


def design_axis(axis: AxisConfig, period_s: float, *, robust: tuple[str, ...] = DEFAULT_ROBUST,
                min_margin: float = DEFAULT_MIN_MARGIN) -> AxisDesigns:
    """Design the compensated law of ``axis`` at the centre, then at every other local
    gradient its spring presents; ``StabilityError`` (one line, naming the axis, the
    gradient and the cause) at the first refused design."""
    centre_loop = loop_of(axis, period_s)
    k_centre = float(centre_loop.k)
    made: dict[float, CompensatedDesign] = {}
    for k in (k_centre, *axis_gradients(axis)):
        if k in made:
            continue
        try:
            made[k] = design_compensated(centre_loop.replace(gradient_n_per_m=k), axis.zeta,
                                         robust=robust, min_margin=min_margin)
        except (StabilityError, AnalysisError) as err:
            raise StabilityError(f"axis {axis.axis.label} (gradient {k:g} N/m): {err}"
                                 ) from None
    ks = tuple(sorted(float(k) for k in axis_gradients(axis)))
    return AxisDesigns(centre=made[k_centre], gradients_n_per_m=ks,
                       designs=tuple(made[k] for k in ks))
