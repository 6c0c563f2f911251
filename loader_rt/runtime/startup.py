"""Start-up: everything a run refuses or decides before anything is opened.

The bus budget (a one-line ``ConfigError`` above ``bus.load_limit``), the stability
guard (a refused compensated design is a one-line ``StabilityError``; a legacy loop
that the sampled analysis finds unstable, a warning or a refusal), and the pilot's
input placed on the run's time base (a frame instant after the engagement settles;
``@async`` half a frame earlier).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from loader_rt.config import Profile
from loader_rt.flight.config import FlightConfig
from loader_rt.messages import Axis, CommandMode
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.pilot import Sine, Step, parse_input
from loader_rt.rates import BusBudget
from loader_rt.runtime import guard
from loader_rt.runtime.budget import check_budget
from loader_rt.runtime.links import wire_contract
from loader_rt.runtime.report import PilotStep
from loader_rt.runtime.sim import Shifted


@dataclass(frozen=True)
class StartUp:
    """What a run decided before anything was opened."""

    budget: BusBudget
    warnings: list[str]
    pilot: PilotForce
    """The pilot's force on the run's time base."""
    step: PilotStep | None
    """The step the pilot makes, if the input is a step (its response is identified)."""
    axis_designs: dict[Axis, Any] = field(default_factory=dict)
    """Compensated mode: every design of every axis, made once (guard and law tables)."""

    @property
    def designs(self) -> dict[Axis, Any]:
        """Compensated mode: the centre design of every axis."""
        return {axis: d.centre for axis, d in self.axis_designs.items()}


def pilot_timing(profile: Profile, settle_s: float) -> tuple[float, float]:
    """Nominal pilot start (a frame instant after engagement) and the ``@async`` instant."""
    t = profile.period_s
    engaged = profile.loader.fade_in_s * 2 + 2 * t + settle_s
    n = math.ceil(engaged / t) + 1
    start = n * t
    return start, start - t / 2


def place_pilot(spec: str, profile: Profile, settle_s: float
                ) -> tuple[PilotForce, PilotStep | None]:
    """The pilot input ``spec`` (one parse) on the run's time base, and its step."""
    start, async_time = pilot_timing(profile, settle_s)
    base = parse_input(spec, async_time_s=0.0)
    if isinstance(base, Step):
        when = async_time if base.asynchronous else start + base.t_step_s
        return (Step(base.amplitude_n, when, asynchronous=base.asynchronous),
                PilotStep(when, base.amplitude_n, base.asynchronous))
    if isinstance(base, Sine) or spec.strip().lower() != "none":
        return Shifted(base, start), None
    return base, None


def start_up(profile: Profile, *, pilot: str, settle_s: float, switch_mode: bool,
             allow_unstable: bool, flight: FlightConfig | None) -> StartUp:
    """Check ``profile`` for this run and place the pilot (raises before anything opens)."""
    budget = check_budget(profile, contract=wire_contract(profile), switch_mode=switch_mode and profile.mode is CommandMode.GRADIENT)
    warnings: list[str] = []
    axis_designs: dict[Axis, Any] = {}
    if profile.compensated:
        axis_designs = guard.compensated_designs(profile)
    elif profile.mode is CommandMode.LEGACY:
        warnings = guard.check_legacy(profile, allow_unstable=allow_unstable)
        if flight is not None:  # every gradient the q-feel schedule can reach
            warnings += guard.check_schedules(profile, flight, allow_unstable=allow_unstable)
    force, step = place_pilot(pilot, profile, settle_s)
    return StartUp(budget, warnings, force, step, axis_designs)


__all__ = ["StartUp", "pilot_timing", "place_pilot", "start_up"]
