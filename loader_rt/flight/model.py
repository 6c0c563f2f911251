"""The boundary between the frame loop and a flight model.

One small, synchronous interface (:class:`FlightModel`) that both the embedded
JSBSim model and the UDP link to an external simulator implement. The feel
computer stays pure: it never sees the model, only a :class:`FlightState`.

Where in the frame it is called, and with what delay
----------------------------------------------------

The frame loop (``loader_rt.runtime.loop``) runs, every frame ``n`` at
``t_n = n T``: **publish** the commands computed in frame ``n-1``; **read** the
loader state ``x[n]``, ``x'[n]``; **compute**. The flight model is called once
per frame inside *compute*, after the read and before the feel computer::

    state = model.step(Controls(time_s=t_n, axes=(ControlInput(x[n], x'[n], F[n]), ...)))
    feel command for frame n  <-  state.n_z_g, state.dynamic_pressure_pa, ...
    published at t_{n+1}

- **Embedded model** (:class:`~loader_rt.flight.jsbsim_model.JSBSimModel`):
  ``step`` holds the surface commands made from ``x[n]`` over
  ``[t_n, t_{n+1})`` (a zero-order hold, as a DAC would), integrates a whole
  number of sub-steps and returns the state **at** ``t_{n+1}``. That state
  goes into the command published at ``t_{n+1}``: the bob-weight force
  applied from ``t_{n+1}`` carries the ``n_z`` of that very instant, caused by
  the stick up to ``x[n]``. Stick ``x[n]`` -> ``n_z[n+1]`` -> force applied
  from ``t_{n+1}``: the same one-frame stick-to-force delay as the spring's
  ``K x[n]`` (the brief's section 1 ``z^-1``; in the brief's recursion
  ``delta_e[n]`` is made from ``x[n-1]`` and acts during frame ``n``).
- **External simulator** (:class:`~loader_rt.flight.udp.UdpFlightModel`):
  ``step`` sends the controls made from ``x[n]`` and returns the newest state
  *received* so far. Its delay is the peer's own frame plus the network round
  trip, at least one frame more than the embedded model: ``state.age_s``
  says how old it is, and ``state.stale`` when it is being held.

The model never raises on the frame path: a network fault shows up in the
returned state (``stale``, ``feel_blend``) and in counters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from loader_rt.errors import LoaderError
from loader_rt.messages import Axis

G_M_PER_S2 = 9.80665
"""Standard gravity: one g."""


class FlightLinkError(LoaderError, OSError):
    """The link to an external simulator could not be opened (e.g. port in use).

    (Lives here until the lead moves it to ``loader_rt.errors``.)
    """


@dataclass(frozen=True, slots=True)
class ControlInput:
    """One loaded axis as the loop samples it this frame."""

    position_m: float
    """Stick position ``x[n]`` (positive = pull / right / right pedal)."""
    velocity_m_per_s: float = 0.0
    """Stick velocity ``x'[n]``."""
    pilot_force_n: float | None = None
    """Pilot-side force, if the loader measures it."""


@dataclass(frozen=True, slots=True)
class Controls:
    """Everything the loop hands the flight model in one frame."""

    time_s: float
    """Frame instant ``t_n`` on the loop's clock."""
    axes: Mapping[Axis, ControlInput] = field(default_factory=dict)
    """The loaded axes; an axis not given is at rest (position 0)."""


@dataclass(frozen=True, slots=True)
class FlightState:
    """The flight state the feel computer uses (SI units)."""

    time_s: float
    """When the state holds: the model's own time (embedded), or the arrival time
    of its packet on the loop's event-loop clock (UDP link)."""
    n_z_g: float
    """Pilot-station normal load factor [g]: +1 in level flight, up positive."""
    dynamic_pressure_pa: float
    """True dynamic pressure ``q = rho V^2 / 2``."""
    calibrated_airspeed_m_per_s: float
    pitch_trim_norm: float
    """Pitch trim command, normalised (-1 .. 1, FlightGear/JSBSim sign: + nose down);
    NaN when the simulator does not report it (FlightGear's FGNetFDM)."""
    on_ground: bool
    elevator_norm: float = 0.0
    """Elevator position as the model reports it (normalised)."""
    altitude_m: float = 0.0
    age_s: float = 0.0
    """How old the state is on the loop's clock when returned (0: just computed)."""
    stale: bool = False
    """True when no fresh data arrived for the hold limit: the last state is held."""
    feel_blend: float = 1.0
    """How much of the flight-driven feel to apply, 0..1 (0: the profile's static
    feel). Changes by at most one fade step per frame, never jumps."""
    trim_n_z_g: float = math.nan
    """The load factor of the trimmed condition as the model knows it (embedded:
    the trimmed state's; a link: the first settled stretch of its data; NaN:
    not known yet). The bob weight's 1-g reference follows it."""

    def is_finite(self) -> bool:
        """True when every number in the state is finite."""
        return all(
            math.isfinite(v)
            for v in (self.time_s, self.n_z_g, self.dynamic_pressure_pa,
                      self.calibrated_airspeed_m_per_s, self.pitch_trim_norm,
                      self.elevator_norm, self.altitude_m)
        )


@runtime_checkable
class FlightModel(Protocol):
    """A flight model the frame loop drives once per frame (see module doc)."""

    @property
    def period_s(self) -> float:
        """Frame period ``T`` the model advances per :meth:`step`."""
        ...

    @property
    def state(self) -> FlightState:
        """The latest state (after construction: the trimmed initial state)."""
        ...

    def step(self, controls: Controls) -> FlightState:
        """Advance one frame with ``controls`` held; never raises on the frame path."""
        ...

    @property
    def trim_state(self) -> FlightState | None:
        """The trimmed condition (embedded: from JSBSim's trim; a link: measured from
        the simulator's settled data, ``None`` until then)."""
        ...

    def counters(self) -> dict[str, int]:
        """Fault and traffic counters for the run summary."""
        ...

    def take_events(self) -> list[Any]:
        """Link events since the last call (``loader_rt.flight.link.LinkEvent``;
        none from an embedded model)."""
        ...

    def close(self) -> None:
        """Release the model's resources (idempotent)."""
        ...
