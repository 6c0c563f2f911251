"""Flight-data plausibility: what a simulator packet may claim before the feel uses it.

A well-formed packet from the right address can still be absurd (a test
injector, a simulator glitch, a replayed stream): 40 g at 2000 kt rendered as
bob weight and q-feel swings the stick force by tens of newtons from one
loader state to the next. Every accepted sample passes two checks, limits from
the profile's ``[flight.plausibility]`` table (defaults below):

- **range**: load factor, calibrated airspeed, dynamic pressure and altitude
  inside what any aircraft this loader simulates can reach;
- **rate**: the step in ``n_z`` and in ``q`` since the last *accepted* sample
  no larger than the airframe can do in that time, ``rate * max(dt,
  rate_floor_s)`` (the floor: packets bunched by the network arrive with
  ``dt ~ 0``, and a real step over one simulator frame is judged over at
  least ``rate_floor_s``).

A rejected sample is never used. A run of ``reject_run`` rejections in a row
makes the link *suspect*: stale, and the feel fades to the static feel as on
loss (``loader_rt.flight.link``). A simulator that really jumped (restarted
at another condition) sends a stream that is consistent with itself but not
with the last accepted sample: after ``restart_after`` consecutive samples
each rate-plausible against the one before, the new stream is accepted as a
**restart** (the reference moves to it; the trim is measured again).

Pure: no I/O, no clock (times are arguments).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from loader_rt.errors import ConfigError


class Verdict(enum.Enum):
    """The judgement of one sample (the value is the counter and metric label)."""

    OK = "ok"
    RESTART = "restart"
    """Accepted as the start of a new, self-consistent stream."""
    N_Z_RANGE = "n_z_range"
    AIRSPEED_RANGE = "airspeed_range"
    Q_RANGE = "q_range"
    ALTITUDE_RANGE = "altitude_range"
    N_Z_RATE = "n_z_rate"
    Q_RATE = "q_rate"

    @property
    def accepted(self) -> bool:
        return self is Verdict.OK or self is Verdict.RESTART


REJECTS = tuple(v for v in Verdict if not v.accepted)

KT_M_PER_S = 1852.0 / 3600.0


@dataclass(frozen=True, slots=True)
class Plausibility:
    """Range and rate limits of flight data (``[flight.plausibility]``)."""

    n_z_min_g: float = -5.0
    n_z_max_g: float = 10.0
    airspeed_max_kts: float = 1000.0
    """Calibrated airspeed (a negative one is refused too)."""
    dynamic_pressure_max_pa: float = 150_000.0
    """About Mach 1.3 at sea level."""
    altitude_min_m: float = -500.0
    altitude_max_m: float = 30_000.0
    n_z_rate_g_per_s: float = 20.0
    """Faster than any airframe's load-factor onset (a hard pull is a few g/s)."""
    dynamic_pressure_rate_pa_per_s: float = 30_000.0
    """``d(rho V^2/2)/dt``: 300 m/s at sea level with 8 g of longitudinal acceleration."""
    rate_floor_s: float = 0.05
    reject_run: int = 3
    restart_after: int = 16

    def __post_init__(self) -> None:
        where = "flight.plausibility"
        for name in ("n_z_min_g", "n_z_max_g", "airspeed_max_kts", "dynamic_pressure_max_pa",
                     "altitude_min_m", "altitude_max_m", "n_z_rate_g_per_s",
                     "dynamic_pressure_rate_pa_per_s", "rate_floor_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{where}.{name} must be a finite number, got {v!r}")
        for lo, hi in (("n_z_min_g", "n_z_max_g"), ("altitude_min_m", "altitude_max_m")):
            if not getattr(self, lo) < getattr(self, hi):
                raise ConfigError(f"{where}.{lo} must be below {where}.{hi}")
        if not self.n_z_min_g < 1.0 < self.n_z_max_g:
            raise ConfigError(f"{where}: 1 g must lie between n_z_min_g and n_z_max_g")
        for name in ("airspeed_max_kts", "dynamic_pressure_max_pa", "n_z_rate_g_per_s",
                     "dynamic_pressure_rate_pa_per_s", "rate_floor_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{where}.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("reject_run", "restart_after"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{where}.{name} must be an integer >= 1, got {v!r}")


PLAUSIBILITY_KEYS = frozenset(Plausibility.__dataclass_fields__)


def plausibility_from_dict(data: Any) -> Plausibility:
    """A validated :class:`Plausibility` from its TOML table (missing keys: defaults)."""
    if not isinstance(data, dict):
        raise ConfigError("flight.plausibility must be a table")
    unknown = sorted(set(data) - PLAUSIBILITY_KEYS)
    if unknown:
        raise ConfigError(f"flight.plausibility: unknown key {unknown[0]!r} "
                          f"(known: {', '.join(sorted(PLAUSIBILITY_KEYS))})")
    return Plausibility(**data)


@dataclass(frozen=True, slots=True)
class Claim:
    """What a sample claims, in SI: the part plausibility judges."""

    n_z_g: float
    calibrated_airspeed_m_per_s: float
    dynamic_pressure_pa: float
    altitude_m: float


def range_verdict(limits: Plausibility, c: Claim) -> Verdict:
    """:attr:`Verdict.OK` or the first range the claim leaves (non-finite leaves them all)."""
    if not limits.n_z_min_g <= c.n_z_g <= limits.n_z_max_g:
        return Verdict.N_Z_RANGE
    if not 0.0 <= c.calibrated_airspeed_m_per_s <= limits.airspeed_max_kts * KT_M_PER_S:
        return Verdict.AIRSPEED_RANGE
    if not 0.0 <= c.dynamic_pressure_pa <= limits.dynamic_pressure_max_pa:
        return Verdict.Q_RANGE
    if not limits.altitude_min_m <= c.altitude_m <= limits.altitude_max_m:
        return Verdict.ALTITUDE_RANGE
    return Verdict.OK


def rate_verdict(limits: Plausibility, before: Claim, after: Claim, dt_s: float) -> Verdict:
    """:attr:`Verdict.OK` or the rate the step from ``before`` to ``after`` exceeds."""
    dt = max(dt_s, limits.rate_floor_s)
    if abs(after.n_z_g - before.n_z_g) > limits.n_z_rate_g_per_s * dt:
        return Verdict.N_Z_RATE
    if abs(after.dynamic_pressure_pa - before.dynamic_pressure_pa) > (
            limits.dynamic_pressure_rate_pa_per_s * dt):
        return Verdict.Q_RATE
    return Verdict.OK


class PlausibilityFilter:
    """Judges a stream of samples (see the module doc); pure state, times given."""

    def __init__(self, limits: Plausibility) -> None:
        self.limits = limits
        self._last: tuple[Claim, float] | None = None
        self._chain: tuple[Claim, float, int] | None = None
        self.run = 0
        """Consecutive rejected samples (0 after an accepted one)."""

    @property
    def suspect(self) -> bool:
        """A run of ``reject_run`` rejections: the link is stale until a sample passes."""
        return self.run >= self.limits.reject_run

    def judge(self, c: Claim, t_s: float) -> Verdict:
        """The verdict of ``c`` arriving at ``t_s`` (and the filter's new state)."""
        limits = self.limits
        verdict = range_verdict(limits, c)
        if verdict is Verdict.OK and self._last is not None:
            last, t_last = self._last
            verdict = rate_verdict(limits, last, c, t_s - t_last)
            if verdict is not Verdict.OK:
                chain = self._chain
                n = 1
                if chain is not None and rate_verdict(
                        limits, chain[0], c, t_s - chain[1]) is Verdict.OK:
                    n = chain[2] + 1
                if n >= limits.restart_after:
                    verdict = Verdict.RESTART
                else:
                    self._chain = (c, t_s, n)
        if verdict.accepted:
            self._last, self._chain, self.run = (c, t_s), None, 0
        else:
            self.run += 1
        return verdict
