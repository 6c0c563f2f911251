"""Flight-model configuration: aircraft, condition, link, per-axis mapping, q-feel.

Frozen and validated once, like ``loader_rt.config``; every bad value raises
:class:`~loader_rt.errors.ConfigError` naming its key. The TOML form is one
``[flight]`` table (``flight_config_from_dict`` takes its contents)::

    [flight]
    aircraft = "T38"                 # any JSBSim aircraft name
    altitude_ft = 10000.0            # initial condition, trimmed at start
    airspeed_kts = 300.0             # calibrated
    link = "embedded"                # or "fg:127.0.0.1:5500:5501"
    bob_weight = "total"             # or "manoeuvre" (paper Fig. 7(a) / 7(b))
    trim_follow_s = inf              # manoeuvre mode: reference n_z follower (inf = held)
    substep_rate_hz = 120.0          # JSBSim integrates at least this fast
    stale_after_frames = 3           # link: hold the last state after this many empty frames
    fade_after_s = 0.25              # link: after this gap fade to the static feel ...
    fade_s = 0.5                     # ... over this time (and back when data returns)

    [flight.axes.pitch]
    control = "elevator"             # elevator | aileron | rudder
    travel_m = 0.15                  # stick travel for a full (normalised 1) surface command
    sign = -1                        # pull (+x) is nose up: JSBSim/FlightGear elevator -1

    [flight.axes.pitch.schedule]     # optional q-feel (loader_rt.feel.schedule)
    over = "dynamic_pressure_pa"
    at = [5000.0, 15000.0, 30000.0]
    gradient_n_per_m = [900.0, 1751.26, 2600.0]

Units: SI except where the key names the customary unit of flight-test
practice (``altitude_ft``, ``airspeed_kts``), converted by the properties.
Pure: no I/O.
"""

from __future__ import annotations

import enum
import ipaddress
import math
from dataclasses import dataclass, field
from typing import Any

from loader_rt.config import axis_tables, check_keys, number
from loader_rt.errors import ConfigError
from loader_rt.feel.schedule import FeelSchedule, make_schedule
from loader_rt.messages import Axis

FT_M = 0.3048
KT_M_PER_S = 1852.0 / 3600.0

CONTROLS = ("elevator", "aileron", "rudder")
DEFAULT_CONTROL = {Axis.PITCH: "elevator", Axis.ROLL: "aileron", Axis.YAW: "rudder"}
DEFAULT_SIGN = {Axis.PITCH: -1, Axis.ROLL: 1, Axis.YAW: 1}
"""FlightGear/JSBSim conventions: elevator +1 is nose down (stick forward),
aileron +1 rolls right, rudder +1 yaws right. The loader's +x is pull, right
stick, right pedal, so only pitch flips."""


class BobWeightMode(enum.Enum):
    """How the model's ``n_z`` becomes bob-weight force (see ``loader_rt.flight.bobweight``)."""

    TOTAL = "total"
    """Paper Fig. 7(a): ``K_b (n_z - 1)`` from the model's total ``n_z``, all in the fast path."""
    MANOEUVRE = "manoeuvre"
    """Paper Fig. 7(b): ``K_b (n_z - n_ref)`` in the fast path; the 1-g/trim part
    trimmed out, what the reference has followed held as a slow trim force."""


@dataclass(frozen=True, slots=True)
class AxisMapping:
    """Which surface one loaded axis drives, and how stick travel maps to it."""

    axis: Axis
    control: str
    """``elevator``, ``aileron`` or ``rudder``."""
    travel_m: float = 0.15
    """Stick displacement that commands a full (normalised 1) surface deflection."""
    sign: int = 1
    """+1 or -1: surface command sign for positive stick position."""
    schedule: FeelSchedule | None = None
    """Optional feel schedule (q-feel) for this axis."""

    def __post_init__(self) -> None:
        where = f"flight.axes.{self.axis.label}"
        if self.control not in CONTROLS:
            raise ConfigError(
                f"{where}.control must be one of {', '.join(CONTROLS)}, got {self.control!r}"
            )
        if not (isinstance(self.travel_m, int | float) and math.isfinite(self.travel_m)
                and self.travel_m > 0):
            raise ConfigError(f"{where}.travel_m must be a positive number, got {self.travel_m!r}")
        if self.sign not in (1, -1):
            raise ConfigError(f"{where}.sign must be 1 or -1, got {self.sign!r}")

    def command_norm(self, position_m: float) -> float:
        """Normalised surface command for stick ``position_m``, limited to [-1, 1]
        (a non-finite position commands neutral)."""
        if not math.isfinite(position_m):
            return 0.0
        u = self.sign * position_m / self.travel_m
        return max(-1.0, min(1.0, u))

    def position_m(self, command_norm: float) -> float:
        """Stick position for a normalised surface command (inverse of :meth:`command_norm`)."""
        return self.sign * command_norm * self.travel_m


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """An external simulator link, parsed from ``fg:HOST:FDM_PORT:CTRLS_PORT``.

    We listen for FGNetFDM packets on ``HOST:FDM_PORT`` and send FGNetCtrls
    packets to ``HOST:CTRLS_PORT``.
    """

    scheme: str
    host: str
    fdm_port: int
    ctrls_port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.fdm_port}:{self.ctrls_port}"


def parse_link_spec(text: str, *, key: str = "flight.link") -> LinkSpec | None:
    """``None`` for ``embedded``, else the :class:`LinkSpec` of ``fg:HOST:PORT:PORT``."""
    if not isinstance(text, str):
        raise ConfigError(f"{key} must be a string, got {text!r}")
    if text.strip() == "embedded":
        return None
    parts = text.strip().split(":")
    usage = f"{key} must be 'embedded' or 'fg:HOST:FDM_PORT:CTRLS_PORT', got {text!r}"
    if len(parts) != 4 or parts[0] != "fg":
        raise ConfigError(usage)
    scheme, host, fdm_text, ctrls_text = parts
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ConfigError(f"{key}: host must be an IPv4 address, got {host!r}") from None
    ports = []
    for name, p in (("FDM_PORT", fdm_text), ("CTRLS_PORT", ctrls_text)):
        try:
            port = int(p)
        except ValueError:
            raise ConfigError(f"{key}: {name} must be an integer, got {p!r}") from None
        if not 1 <= port <= 65535:
            raise ConfigError(f"{key}: {name} must be in 1..65535, got {port}")
        ports.append(port)
    return LinkSpec(scheme, host, ports[0], ports[1])


def _default_axes() -> tuple[AxisMapping, ...]:
    return (AxisMapping(Axis.PITCH, "elevator", 0.15, -1),)


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """Everything about the flight model, validated at construction."""

    aircraft: str = "T38"
    altitude_ft: float = 10_000.0
    airspeed_kts: float = 300.0
    """Calibrated airspeed of the initial, trimmed condition."""
    link: str = "embedded"
    axes: tuple[AxisMapping, ...] = field(default_factory=_default_axes)
    bob_weight: BobWeightMode = BobWeightMode.TOTAL
    trim_follow_s: float = math.inf
    substep_rate_hz: float = 120.0
    stale_after_frames: int = 3
    fade_after_s: float = 0.25
    fade_s: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.aircraft, str) and self.aircraft.strip()):
            raise ConfigError(f"flight.aircraft must be a JSBSim aircraft name, got {self.aircraft!r}")
        _number_in("flight.altitude_ft", self.altitude_ft, -1_000.0, 100_000.0)
        _number_in("flight.airspeed_kts", self.airspeed_kts, 1.0, 2_000.0)
        parse_link_spec(self.link)
        seen: set[Axis] = set()
        for m in self.axes:
            if m.axis in seen:
                raise ConfigError(f"flight.axes.{m.axis.label} is configured twice")
            seen.add(m.axis)
        controls = [m.control for m in self.axes]
        if len(set(controls)) != len(controls):
            raise ConfigError("flight.axes: two axes drive the same control")
        if not isinstance(self.bob_weight, BobWeightMode):
            raise ConfigError("flight.bob_weight must be 'total' or 'manoeuvre'")
        if not (self.trim_follow_s > 0):
            raise ConfigError(f"flight.trim_follow_s must be positive (inf = held), got {self.trim_follow_s!r}")
        _number_in("flight.substep_rate_hz", self.substep_rate_hz, 1.0, 100_000.0)
        if not (isinstance(self.stale_after_frames, int) and self.stale_after_frames >= 1):
            raise ConfigError(
                f"flight.stale_after_frames must be an integer >= 1, got {self.stale_after_frames!r}"
            )
        _number_in("flight.fade_after_s", self.fade_after_s, 0.0, 60.0)
        _number_in("flight.fade_s", self.fade_s, 1e-3, 60.0)  # > 0: a fade, never a step

    @property
    def altitude_m(self) -> float:
        return self.altitude_ft * FT_M

    @property
    def airspeed_m_per_s(self) -> float:
        return self.airspeed_kts * KT_M_PER_S

    @property
    def link_spec(self) -> LinkSpec | None:
        """``None`` for the embedded model, else the parsed external link."""
        return parse_link_spec(self.link)

    def mapping(self, axis: Axis) -> AxisMapping | None:
        """The mapping of ``axis``, or ``None`` if it drives no control."""
        for m in self.axes:
            if m.axis is axis:
                return m
        return None

    def substeps(self, period_s: float) -> int:
        """Whole number of model sub-steps per frame of ``period_s``: the
        smallest that integrates at least at ``substep_rate_hz``."""
        return max(1, math.ceil(period_s * self.substep_rate_hz - 1e-9))


def _number_in(key: str, value: Any, lo: float, hi: float) -> None:
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not math.isfinite(value) or not lo <= value <= hi):
        raise ConfigError(f"{key} must be a number in [{lo:g}, {hi:g}], got {value!r}")


# --------------------------------------------------------------------------- parsing

_TOP = {"aircraft", "altitude_ft", "airspeed_kts", "link", "axes", "bob_weight",
        "trim_follow_s", "substep_rate_hz", "stale_after_frames", "fade_after_s", "fade_s"}
_AXIS = {"control", "travel_m", "sign", "schedule"}
_SCHEDULE = {"over", "at", "gradient_n_per_m", "breakout_n", "damping_n_s_per_m"}


def _column(key: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key} must be a list of numbers, got {value!r}")
    return tuple(number(key, v) for v in value)


def schedule_from_dict(data: Any, *, where: str) -> FeelSchedule:
    """A validated :class:`FeelSchedule` from its TOML table."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table")
    check_keys(where, data, _SCHEDULE)
    for required in ("over", "at", "gradient_n_per_m"):
        if required not in data:
            raise ConfigError(f"{where}.{required} is required")
    return make_schedule(
        str(data["over"]),
        _column(f"{where}.at", data["at"]),
        _column(f"{where}.gradient_n_per_m", data["gradient_n_per_m"]),
        breakout_n=_column(f"{where}.breakout_n", data.get("breakout_n", [])),
        damping_n_s_per_m=_column(f"{where}.damping_n_s_per_m", data.get("damping_n_s_per_m", [])),
        where=where,
    )


def flight_config_from_dict(data: dict[str, Any]) -> FlightConfig:
    """Build and validate a :class:`FlightConfig` from the ``[flight]`` TOML table."""
    if not isinstance(data, dict):
        raise ConfigError("flight must be a table")
    check_keys("flight", data, _TOP)
    kwargs: dict[str, Any] = {}
    for key in ("altitude_ft", "airspeed_kts", "trim_follow_s", "substep_rate_hz",
                "fade_after_s", "fade_s"):
        if key in data:
            kwargs[key] = number(f"flight.{key}", data[key])
    for key in ("aircraft", "link"):
        if key in data:
            if not isinstance(data[key], str):
                raise ConfigError(f"flight.{key} must be a string, got {data[key]!r}")
            kwargs[key] = data[key]
    if "stale_after_frames" in data:
        v = data["stale_after_frames"]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"flight.stale_after_frames must be an integer, got {v!r}")
        kwargs["stale_after_frames"] = v
    if "bob_weight" in data:
        try:
            kwargs["bob_weight"] = BobWeightMode(str(data["bob_weight"]).lower())
        except ValueError:
            raise ConfigError(
                f"flight.bob_weight must be 'total' or 'manoeuvre', got {data['bob_weight']!r}"
            ) from None
    if "axes" in data:
        axes_data = data["axes"]
        if not isinstance(axes_data, dict):
            raise ConfigError("flight.axes must be a table of [flight.axes.<pitch|roll|yaw>]")
        axes = []
        for axis, where, values in axis_tables("flight.axes", axes_data, _AXIS):
            sign = values.get("sign", DEFAULT_SIGN[axis])
            if isinstance(sign, bool) or not isinstance(sign, int | float) or sign not in (1, -1):
                raise ConfigError(f"{where}.sign must be 1 or -1, got {sign!r}")
            axes.append(AxisMapping(
                axis=axis,
                control=str(values.get("control", DEFAULT_CONTROL[axis])),
                travel_m=number(f"{where}.travel_m", values.get("travel_m", 0.15)),
                sign=int(sign),
                schedule=(schedule_from_dict(values["schedule"], where=f"{where}.schedule")
                          if "schedule" in values else None),
            ))
        kwargs["axes"] = tuple(sorted(axes, key=lambda m: m.axis))
    return FlightConfig(**kwargs)
