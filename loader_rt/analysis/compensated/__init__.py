"""Compensated force mode: a z-domain force law that gives a force-only loader at a
slow frame rate the continuous stick's poles (issue 12; brief sections 1, 2 and 5).

The loop is the brief's (sections 1-2): a continuous stick ``m x'' + b x' = F_s - f``
with the feedback ``f`` output through a zero-order hold one frame late. Only the law
computing ``f[n]`` (the force applied during ``[nT, (n+1)T)``) changes. It is a
fixed-order digital compensator that uses the sampled positions, the last sampled
velocity and the forces already applied (which the computer knows exactly):

    q[n] = sum_i alpha_i x[n-i] + beta v[n-1] - sum_i e_i q[n-i]      (i = 1 .. d)
    f[n] = q[n] + w[n]

``w[n]`` is the feed-forward part that is not compensated: the trim force, the
dynamic bob weight ``K1 delta_e[n]`` when the elevator actuator has a lag (the
brief's ``delta_e[n] = a4 delta_e[n-1] + a5 x[n-1]``) and, for a nonlinear spring,
the remainder ``F_s(x[n-1]) - K x[n-1]`` about the local gradient. ``q[n-i]`` is
always *applied force minus feed-forward*, so with a fade gain or a force limit the
law keeps an exact record of what the stick felt (this is what makes a fade by
output scaling stable, see below). Without actuator lag the bob weight is exactly
``K1 K2 x[n-1]`` (brief section 2) and is folded into the gradient the compensator
renders: ``K_x = K + K1 K2``.

Why this structure. With ``X/U`` the ZOH pulse transfer of the stick (``Nx(z) / D(z)``,
``D = (z - 1)(z - a3)``, ``Nx = a2 z + m a1^2 - a2 a3``) and ``V/U = a1 (z - 1) / D``,
the law is ``Q = (nx X + nv V) / den`` with ``den = z^d + e_1 z^(d-1) + ... + e_d``,
``nx = sum alpha_i z^(d-i)``, ``nv = beta z^(d-1)``; strictly proper, so the one-frame
delay is respected. The closed-loop characteristic polynomial

    char(z) = den L D + (nx L + K1 a5 den) Nx + nv L a1 (z - 1),   L = z - a4 (lag) or 1

is *affine* in the ``2d + 1`` gains ``theta = (alpha, beta, e)``, so every design
condition below is one linear equation and the design is one small linear solve:

1. the dominant pair at the continuous poles ``p = exp(s_c T)``,
   ``s_c = omega_c (-zeta + j sqrt(1 - zeta^2))``, ``omega_c = sqrt((K + K1 K2) / m)``
   (two real equations);
2. exact static stiffness: ``nx(1) = K_x den(1)`` (the spring feels right at rest);
3. robustness to the stick mass (order 4): ``dp/dm`` of the sampled loop equals that
   of the continuous target ``m s^2 + b_c s + K_eff`` (two equations). A loader whose
   mass differs from the model then moves its poles the way the all-analog stick of
   that mass would, to first order;
4. all remaining poles at ``z = 0`` (deadbeat: the lowest coefficients of ``char``
   vanish), except, with actuator lag, one pole that the lag adds and the design
   leaves free (it stays near ``a4 = exp(-T / tau)``; the stability guard checks it).

Order 2 (``d = 2``, 5 gains: conditions 1, 2, 4) is the minimal complete design; order 4
(9 gains: 1-4) is the default. Hardware damping: any value works for the nominal design,
but the law is only stable *on its own* (a clamped stick, a stop) when the loader has
enough: about ``2 b_c`` at ``omega_c T / 2 pi = 0.2`` (:func:`check_law` refuses it otherwise);
that also keeps a case-I step's peak near the continuous 1.05 (with ``b_c`` alone the stick
flies free for ``2T`` and reaches 1.33 before any feedback can act). The 2-gain structure of the issue
(``K x[n-1] + g1 (x[n-1] - x[n-2]) + b1 v[n-1]``) places the pair but leaves a lightly
damped second pair (zeta ~ 0.1 at ``|z|`` ~ 0.89) at ``omega_c T / 2 pi = 0.2``, which is
why the command history is used here.

Fading. Scaling the law's output by a gain ``g`` while ``q`` records the force actually
applied gives ``char_g = (1 - g) z^d L' D + g char`` (``L'`` the lag factor): with all
free poles at 0 this is ``z^d`` times a convex combination of the bare stick and the
target pair, which is stable for every ``0 < g <= 1`` (the stable quadratics form a
convex set). :func:`closed_loop_poles` takes ``gain`` so this is checked, not assumed.

Everything here is pure numpy on scalars (one design at a time, ~0.3 ms). The package,
one module per concern: :mod:`.polynomials` and :mod:`.plant` (the loop's fixed parts),
:mod:`.law` (a design's gains and the characteristic polynomial), :mod:`.design` (the
solve) with :mod:`.refusals` (margin and law checks), :mod:`.poles` (poles and the stick
mode), :mod:`.response` (frequency and step responses), :mod:`.margins` (mismatch
margins), :mod:`.figures` (the ``analyze`` summary) and :mod:`.axis_designs` (the designs
of one configured axis, shared by the guard and the feel computer). Identification of
the pair from a response (:func:`fit_pair`) lives in :mod:`loader_rt.analysis.identify`.
"""

from loader_rt.analysis.compensated.axis_designs import AxisDesigns, design_axis
from loader_rt.analysis.compensated.design import design_compensated
from loader_rt.analysis.compensated.figures import summary
from loader_rt.analysis.compensated.identified import PlantFit, fit_plant, model_response
from loader_rt.analysis.compensated.law import (
    DEFAULT_MIN_MARGIN,
    DEFAULT_ROBUST,
    CompensatedDesign,
    characteristic,
    default_order,
    target_pole_s,
)
from loader_rt.analysis.compensated.margins import MARGIN_FREQUENCY_RATIO, Margins, margins
from loader_rt.analysis.compensated.plant import Plant, plant_polynomials
from loader_rt.analysis.compensated.poles import (
    closed_loop_poles,
    stick_mode,
    target_s,
    tracked_mode,
)
from loader_rt.analysis.compensated.refusals import (
    check_law,
    check_margin,
    law_pole_radius,
    law_poles,
    margin_threshold,
)
from loader_rt.analysis.compensated.response import (
    continuous_reference,
    frequency_response,
    step_response,
)
from loader_rt.analysis.identify import StickMode, characteristic_order, fit_pair

__all__ = [
    "DEFAULT_MIN_MARGIN",
    "DEFAULT_ROBUST",
    "MARGIN_FREQUENCY_RATIO",
    "AxisDesigns",
    "CompensatedDesign",
    "Margins",
    "Plant",
    "PlantFit",
    "StickMode",
    "characteristic",
    "characteristic_order",
    "check_law",
    "check_margin",
    "closed_loop_poles",
    "continuous_reference",
    "default_order",
    "design_axis",
    "design_compensated",
    "fit_pair",
    "fit_plant",
    "frequency_response",
    "law_pole_radius",
    "law_poles",
    "margin_threshold",
    "margins",
    "model_response",
    "plant_polynomials",
    "step_response",
    "stick_mode",
    "summary",
    "target_pole_s",
    "target_s",
    "tracked_mode",
]
