"""The sampled-data analysis of the 1977 NASA Langley control-loader study.

Pure numpy (brief sections 1-5): the recursive step response of the sampled
loop (cases I and II), the all-analog loop, closed-loop eigenvalues and
stability, the paper's step-response estimates, and the design quantities of
its Figs. 10-13. Every function broadcasts over arrays of parameter sets.

Submodules: ``compensated`` (the compensated force mode's z-domain design, issue 12: a
package, one module per concern), ``identify`` (system identification: the ARX fit of a
step response, ``fit_pair``), ``report`` (the summaries ``loader-rt analyze`` prints),
``model`` (the one AxisConfig -> Loop mapping, local gradient of spring tables),
``charts`` (Table I and Figs. 10-13 as CSV/PNG, legacy and compensated), ``numeric``
(finite-or-None), ``paper``. The actuator lag's ``a4``/``a5`` are
:func:`~loader_rt.analysis.loop.lag_coefficients`, everywhere.
"""

from loader_rt.analysis.design import (
    PILOT_FREQUENCY_HZ,
    Design,
    continuous_damping,
    continuous_frequency_response,
    design,
    sampled_damping,
    sampled_frequency_response,
    stable_min_damping,
)
from loader_rt.analysis.loop import (
    Loop,
    Mode,
    closed_loop_matrix,
    closed_loop_poles,
    coefficients,
    continuous_poles,
    continuous_stick_mode,
    is_stable,
    sampled_stick_mode,
    spectral_radius,
    stick_mode_from_s,
    z_to_s,
)
from loader_rt.analysis.step import (
    StepEstimates,
    StepResponse,
    async_initial_state,
    continuous_step_response,
    estimate,
    step_response,
)

__all__ = [
    "PILOT_FREQUENCY_HZ",
    "Design",
    "Loop",
    "Mode",
    "StepEstimates",
    "StepResponse",
    "async_initial_state",
    "closed_loop_matrix",
    "closed_loop_poles",
    "coefficients",
    "continuous_damping",
    "continuous_frequency_response",
    "continuous_poles",
    "continuous_step_response",
    "continuous_stick_mode",
    "design",
    "estimate",
    "is_stable",
    "sampled_damping",
    "sampled_frequency_response",
    "sampled_stick_mode",
    "spectral_radius",
    "stable_min_damping",
    "step_response",
    "stick_mode_from_s",
    "z_to_s",
]
