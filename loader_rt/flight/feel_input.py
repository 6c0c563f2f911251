"""What the flight state does to one axis's feel this frame (pure glue for the loop).

Per frame and axis, from the model's :class:`~loader_rt.flight.model.FlightState`:

1. the q-feel schedule (``loader_rt.feel.schedule``) gives the spring gradient
   (and breakout, damping where the schedule has them) at the state's
   dynamic pressure or airspeed; without a schedule the profile's static
   values stand;
2. the bob weight (``loader_rt.flight.bobweight``) gives its fast and trim
   parts from the state's ``n_z``;
   Its 1-g/trim reference is the state's ``trim_n_z_g`` once the model knows
   it (a link measures it from the simulator's settled data, again after a
   restart);
3. everything is blended toward the profile's static feel by the state's
   ``feel_blend`` (1 = flight-driven, 0 = static, no bob weight): the UDP
   link's fade when data is lost, so the force never steps.

The feel computer then renders ``gradient * x`` (or a table) plus the bob
force, exactly as with the algebraic ``n_z`` today; in gradient mode only
``bob_fast_n`` is resolved into a gradient, ``bob_trim_n`` is the constant
``F_ff`` (brief section 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from loader_rt.feel.schedule import FeelSchedule, evaluate
from loader_rt.flight.bobweight import BobState, bob_weight, initial_bob_state
from loader_rt.flight.config import BobWeightMode
from loader_rt.flight.fade import blend
from loader_rt.flight.model import FlightState


@dataclass(frozen=True, slots=True)
class StaticFeel:
    """The profile's own (static) feel of one axis: what a fade goes back to."""

    gradient_n_per_m: float
    breakout_n: float = 0.0
    damping_n_s_per_m: float = 0.0
    bob_weight_n_per_g: float = 0.0


@dataclass(frozen=True, slots=True)
class FlightFeel:
    """One axis's feel values for this frame."""

    gradient_n_per_m: float
    breakout_n: float
    damping_n_s_per_m: float
    bob_fast_n: float
    """Bob-weight force in the fast path (resolved into the gradient in gradient mode)."""
    bob_trim_n: float
    """Slow bob-weight trim force (a constant offset, ``F_ff``)."""
    n_z_g: float
    blend: float

    @property
    def bob_n(self) -> float:
        return self.bob_fast_n + self.bob_trim_n


def flight_feel(
    static: StaticFeel,
    schedule: FeelSchedule | None,
    state: FlightState,
    memory: BobState,
    *,
    mode: BobWeightMode,
    period_s: float,
    trim_follow_s: float = math.inf,
) -> tuple[BobState, FlightFeel]:
    """The feel of one axis for ``state``; returns the bob-weight memory too."""
    b = min(1.0, max(0.0, state.feel_blend)) if math.isfinite(state.feel_blend) else 0.0
    k, brk, damp = static.gradient_n_per_m, static.breakout_n, static.damping_n_s_per_m
    if schedule is not None:
        feel = evaluate(schedule, getattr(state, schedule.variable))
        k = blend(feel.gradient_n_per_m, static.gradient_n_per_m, b)
        if feel.breakout_n is not None:
            brk = blend(feel.breakout_n, static.breakout_n, b)
        if feel.damping_n_s_per_m is not None:
            damp = blend(feel.damping_n_s_per_m, static.damping_n_s_per_m, b)
    trim = state.trim_n_z_g
    if math.isfinite(trim) and trim != memory.n_trim_g:
        # the simulator's trimmed condition is known (or changed: a restart): the
        # bob weight's reference follows it. In manoeuvre mode that moves the force
        # by K_b times the change of the trimmed n_z (hundredths of a g between two
        # trimmed conditions: a fraction of a newton), once, in settled flight
        memory = initial_bob_state(trim)
    memory, bob = bob_weight(mode, static.bob_weight_n_per_g, state.n_z_g, memory,
                             period_s=period_s, trim_follow_s=trim_follow_s)
    return memory, FlightFeel(
        gradient_n_per_m=k, breakout_n=brk, damping_n_s_per_m=damp,
        bob_fast_n=b * bob.manoeuvre_n, bob_trim_n=b * bob.trim_n,
        n_z_g=state.n_z_g, blend=b,
    )
