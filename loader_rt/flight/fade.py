"""Link health: hold stale flight data, then fade the feel, never step it.

Pure bookkeeping the UDP link runs once per frame (and that any other
external model can reuse):

- a frame without fresh data **holds** the last state; after
  ``stale_after_frames`` such frames the state is flagged ``stale`` and each
  stale frame is counted;
- once the gap exceeds ``fade_after_s`` the **feel blend** ramps from 1 to 0
  over ``fade_s`` (0 = the profile's static feel), and back to 1 over
  ``fade_s`` when data returns.

The ramp ``r`` moves linearly by ``T / fade_s`` per frame and the blend is
its smoothstep ``r^2 (3 - 2 r)``: continuous with a continuous slope, at most
``1.5 T / fade_s`` per frame. A force blended with it (:func:`blend`) changes
per frame by at most that fraction of the difference between the flight
driven and the static feel: no step, whatever the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class FadeParams:
    """Hold/fade limits at one frame period."""

    period_s: float
    stale_after_frames: int = 3
    fade_after_s: float = 0.25
    fade_s: float = 0.5

    @property
    def ramp_step(self) -> float:
        """Change of the linear ramp per frame."""
        return self.period_s / self.fade_s if self.fade_s > 0 else 1.0


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """Per-frame health of a link."""

    frames_since_data: int = 0
    ramp: float = 1.0
    """Linear fade ramp, 0..1."""
    stale: bool = False

    @property
    def blend(self) -> float:
        """Feel blend factor (smoothstep of the ramp), 0..1."""
        r = self.ramp
        return r * r * (3.0 - 2.0 * r)


def health_step(params: FadeParams, health: LinkHealth, fresh: bool, *,
                suspect: bool = False) -> LinkHealth:
    """Next frame's health given whether fresh data arrived during this frame.

    ``suspect`` (a run of implausible data, ``loader_rt.flight.plausibility``):
    stale at once and fading, as after a gap, until good data arrives again.
    """
    frames = 0 if fresh and not suspect else health.frames_since_data + 1
    if suspect:
        frames = max(frames, params.stale_after_frames)
    stale = frames >= params.stale_after_frames
    target = 0.0 if suspect or fading(params, frames) else 1.0
    r = health.ramp
    if r < target:
        r = min(target, r + params.ramp_step)
    elif r > target:
        r = max(target, r - params.ramp_step)
    return LinkHealth(frames_since_data=frames, ramp=r, stale=stale)


def fading(params: FadeParams, frames_since_data: int) -> bool:
    """True once a gap of ``frames_since_data`` frames exceeds ``fade_after_s``."""
    return frames_since_data * params.period_s > params.fade_after_s


def blend(flight_value: float, static_value: float, factor: float) -> float:
    """``static + factor (flight - static)``: the value to apply at blend ``factor``.

    A non-finite ``flight_value`` gives the static value.
    """
    if not math.isfinite(flight_value):
        return static_value
    return static_value + factor * (flight_value - static_value)
