"""Sensor faults of the virtual loader: what it reports, not what its stick does.

A :data:`ReportHook` maps ``(axis, now_s, (position, velocity, force))`` at a reporting
sample to the values the loader's ``LoaderState`` carries. The plant itself is not
touched: the stick keeps moving under the pilot and the loader's law; only its word is
wrong, as with a failed encoder or a hung sensor task whose frames keep their counter.
Used by the fault campaign (``loader_rt.testing.faults``, ``tools/fault_campaign.py``)
and ``loader-rt plant --sensor-fault`` (test rigs). Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Callable, Container
from dataclasses import dataclass, field

from loader_rt.errors import ConfigError
from loader_rt.messages import Axis

Reported = tuple[float, float, float]
"""``(position_m, velocity_m_per_s, force_n)``."""
ReportHook = Callable[[Axis, float, Reported], Reported]


@dataclass
class StuckPosition:
    """From ``at_s`` the position reads what it read then; velocity and force stay live
    (a stuck encoder count with a separate velocity estimate)."""

    at_s: float
    _held: dict[Axis, float] = field(default_factory=dict)

    def __call__(self, axis: Axis, now_s: float, values: Reported) -> Reported:
        x, v, f = values
        if now_s < self.at_s:
            self._held[axis] = x
            return values
        return self._held.setdefault(axis, x), v, f


@dataclass
class FrozenState:
    """From ``at_s`` every state repeats the last one reported before (a hung sensor task
    whose frames still go out with a running alive counter)."""

    at_s: float
    _held: dict[Axis, Reported] = field(default_factory=dict)

    def __call__(self, axis: Axis, now_s: float, values: Reported) -> Reported:
        if now_s < self.at_s:
            self._held[axis] = values
            return values
        return self._held.setdefault(axis, values)


@dataclass
class DeadForce:
    """From ``at_s`` the reported force reads zero while position and velocity stay live
    (a power stage or force sense that failed while the loader still reports engaged)."""

    at_s: float

    def __call__(self, axis: Axis, now_s: float, values: Reported) -> Reported:
        x, v, _ = values
        return values if now_s < self.at_s else (x, v, 0.0)


SENSOR_FAULTS: dict[str, Callable[[float], ReportHook]] = {
    "stuck-position": StuckPosition,
    "frozen": FrozenState,
    "dead-force": DeadForce,
}


def split_timed(spec: str, what: str, known: Container[str], kinds: str) -> tuple[str, float]:
    """``KIND@SECONDS`` as ``(kind, seconds)``: KIND in ``known`` (``kinds`` says which in
    the error), SECONDS in [0, 1e6); a one-line ConfigError naming ``what`` otherwise."""
    kind, sep, at = spec.strip().partition("@")
    if kind not in known or not sep:
        raise ConfigError(f"{what} {spec!r}: use KIND@SECONDS with KIND {kinds}")
    try:
        at_s = float(at)
    except ValueError:
        raise ConfigError(f"{what} {spec!r}: {at!r} is not a time in seconds") from None
    if not 0.0 <= at_s < 1e6:
        raise ConfigError(f"{what} {spec!r}: the time must be in [0, 1e6) s")
    return kind, at_s


def parse_sensor_fault(spec: str) -> ReportHook:
    """``KIND@AT_S`` (``stuck-position@2.0``, ``frozen@2.5``) as a report hook."""
    kind, at_s = split_timed(spec, "sensor fault", SENSOR_FAULTS,
                             f"one of {', '.join(SENSOR_FAULTS)}")
    return SENSOR_FAULTS[kind](at_s)


__all__ = ["SENSOR_FAULTS", "DeadForce", "FrozenState", "ReportHook", "StuckPosition", "parse_sensor_fault",
           "split_timed"]
