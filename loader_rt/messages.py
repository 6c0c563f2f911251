"""Typed messages exchanged between the feel computer and the control loader.

These frozen dataclasses are the only form in which CAN traffic travels inside
loader-rt: ``loader_rt.codec`` turns them into DBC frames and back, and no
string-keyed signal dict leaves the codec. This module is pure (no cantools,
no python-can) so the pure cores may use it.

Units are SI; the unit is part of each field name.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Axis(enum.IntEnum):
    """Control axis. One DMS cockpit loads all three."""

    PITCH = 0
    ROLL = 1
    YAW = 2

    @property
    def label(self) -> str:
        """Lower-case name used in profiles, CLI flags and JSON (``"pitch"``)."""
        return self.name.lower()

    @classmethod
    def parse(cls, text: str) -> Axis:
        """Axis from its lower-case label; raises ``ValueError`` naming the choices."""
        try:
            return cls[text.strip().upper()]
        except KeyError:
            choices = ", ".join(a.label for a in cls)
            raise ValueError(f"unknown axis {text!r} (choose from {choices})") from None


class CommandMode(enum.IntEnum):
    """What the feel computer streams to the loader (brief, sections 1 and 6)."""

    LEGACY = 0
    """Force command ``K x + ...`` computed digitally, held by the loader (ZOH)."""
    GRADIENT = 1
    """Gradient command: the loader renders ``K (x - x0) + b x' + F_ff`` itself."""


class ControlRequest(enum.IntEnum):
    """Requests carried by the mode/control frame."""

    NONE = 0
    ENGAGE = 1
    DISENGAGE = 2
    REARM = 3


@dataclass(frozen=True, slots=True)
class LoaderState:
    """Loader -> feel computer, one per loader sample and axis."""

    axis: Axis
    position_m: float
    velocity_m_per_s: float
    force_n: float
    """Force the loader applies to the stick at this sample (its servo output)."""
    engaged: bool
    mode: CommandMode
    fault: bool
    watchdog_latched: bool


@dataclass(frozen=True, slots=True)
class ForceCommand:
    """Legacy command: the force the loader applies, held until the next one."""

    axis: Axis
    force_n: float


@dataclass(frozen=True, slots=True)
class GradientCommand:
    """Gradient command (the paper's proposed implementation, brief section 6).

    The loader renders ``F = K (x - x0) + b x' + F_ff`` in its own fast loop,
    with ``x0`` from the latest :class:`CentreCommand`.
    """

    axis: Axis
    gradient_n_per_m: float
    damping_n_s_per_m: float
    offset_force_n: float


@dataclass(frozen=True, slots=True)
class CentreCommand:
    """Spring centre ``x0`` for gradient mode (trim moves the centre)."""

    axis: Axis
    centre_m: float


@dataclass(frozen=True, slots=True)
class ControlCommand:
    """Mode/control frame: engage, disengage, select mode, re-arm a latched fault."""

    axis: Axis
    request: ControlRequest
    mode: CommandMode


@dataclass(frozen=True, slots=True)
class FeelTiming:
    """Feel computer -> monitor: the timing of one frame of the feel computer."""

    frame_counter: int
    wake_latency_us: float
    compute_us: float
    overruns: int
    missed: int


@dataclass(frozen=True, slots=True)
class FeelConfig:
    """Feel computer -> monitor: the announcement of its frame rate (on start, then 1 Hz).

    A monitor judges the per-frame messages against ``frame_period_s`` (the rate
    the sender declares) instead of the DBC's fastest cycle time; a message with
    DBC cycle time ``c`` is sent every ``max(1, round(c / frame_period_s))`` frames.
    """

    frame_period_s: float
    mode: CommandMode
    """Command mode streamed at this moment (which command frames to expect)."""
    pitch: bool
    roll: bool
    yaw: bool
    """Axes the feel computer runs."""
    state_period_s: float
    """Period at which it consumes ``LoaderState`` (the newest state once a frame):
    a monitor judges the states' timeliness against it."""
    stopped: bool = False
    """True in the announcement sent after the last frame of a clean shutdown (every
    axis disengaged): the feel computer's frames end here on purpose, so a monitor
    does not count their silence as a stop."""

    @property
    def axes(self) -> tuple[Axis, ...]:
        """The axes the feel computer runs, in axis order."""
        flags = (self.pitch, self.roll, self.yaw)
        return tuple(a for a, on in zip(Axis, flags, strict=True) if on)


Message = (LoaderState | ForceCommand | GradientCommand | CentreCommand | ControlCommand
           | FeelTiming | FeelConfig)
