"""Flight-model configuration: aircraft, condition, link, per-axis mapping, q-feel.

Frozen and validated once, like ``loader_rt.config``; every bad value raises
:class:`~loader_rt.errors.ConfigError` naming its key. The TOML form is one
``[flight]`` table (``flight_config_from_dict`` takes its contents)::

    [flight]
    aircraft = "T38"                 # any JSBSim aircraft name
    altitude_ft = 10000.0            # initial condition, trimmed at start
    airspeed_kts = 300.0             # calibrated
    link = "embedded"                # or "fg:HOST:5500:5501", "xplane:HOST:49000"
    owns_trim = false                # true: the loader writes the simulator's pitch trim
    bob_weight = "total"             # or "manoeuvre" (paper Fig. 7(a) / 7(b))
    trim_follow_s = inf              # manoeuvre mode: reference n_z follower (inf = held)
    substep_rate_hz = 120.0          # JSBSim integrates at least this fast
    stale_after_frames = 3           # link: hold the last state after this many empty frames
    fade_after_s = 0.25              # link: after this gap fade to the static feel ...
    fade_s = 0.5                     # ... over this time (and back when data returns)
    rref_rate_hz = 60                # X-Plane: rate of every RREF subscription

    [flight.plausibility]            # limits of a link's data (loader_rt.flight.plausibility)
    n_z_min_g = -5.0
    n_z_max_g = 10.0
    airspeed_max_kts = 1000.0
    n_z_rate_g_per_s = 20.0          # ... and the other keys of Plausibility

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
import re
from dataclasses import dataclass, field
from typing import Any

from loader_rt.config import axis_tables, check_keys, number
from loader_rt.errors import ConfigError
from loader_rt.feel.schedule import FeelSchedule, make_schedule
from loader_rt.flight.plausibility import Plausibility, plausibility_from_dict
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


LINK_SCHEMES = ("fg", "xplane")
LINK_USAGE = ("'embedded', 'fg:HOST:FDM_PORT:CTRLS_PORT' (FlightGear) or "
              "'xplane:HOST:PORT' (X-Plane 11/12)")
_HOST_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """An external simulator link, parsed from its ``--flight`` text.

    - ``fg:HOST:FDM_PORT:CTRLS_PORT``: we listen for FGNetFDM packets on
      ``FDM_PORT`` and send the generic-protocol controls to ``HOST:CTRLS_PORT``;
    - ``xplane:HOST:PORT``: we send RREF subscriptions and DREF writes to X-Plane
      at ``HOST:PORT`` (its UDP port, 49000 by default) from an ephemeral local
      port, where X-Plane sends the subscribed values back.

    ``HOST`` is an IPv4 address, an IPv6 address (bare or in brackets:
    ``fg:[::1]:5500:5501``) or a host name, resolved when the link opens.
    """

    scheme: str
    host: str
    listen_port: int
    """Local UDP port we receive on (0: an ephemeral one, X-Plane)."""
    send_port: int
    """The simulator's UDP port we send to."""

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        if self.scheme == "xplane":
            return f"xplane:{host}:{self.send_port}"
        return f"{self.scheme}:{host}:{self.listen_port}:{self.send_port}"


def _check_host(host: str, key: str) -> str:
    """An IP literal or a syntactically valid host name (RFC 1123); resolved later."""
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        pass
    name = host[:-1] if host.endswith(".") else host
    if 0 < len(name) <= 253 and all(_HOST_LABEL.match(p) for p in name.split(".")):
        return host
    raise ConfigError(f"{key}: HOST must be an IP address or a host name, got {host!r}")


def _port(key: str, name: str, text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ConfigError(f"{key}: {name} must be an integer, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise ConfigError(f"{key}: {name} must be in 1..65535, got {port}")
    return port


def parse_link_spec(text: str, *, key: str = "flight.link") -> LinkSpec | None:
    """``None`` for ``embedded``, else the :class:`LinkSpec` of an ``fg:`` or
    ``xplane:`` link (see :class:`LinkSpec`); one-line ``ConfigError`` naming ``key``."""
    if not isinstance(text, str):
        raise ConfigError(f"{key} must be a string, got {text!r}")
    text = text.strip()
    if text == "embedded":
        return None
    usage = f"{key} must be {LINK_USAGE}, got {text!r}"
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in LINK_SCHEMES:
        raise ConfigError(usage)
    n_ports = 2 if scheme == "fg" else 1
    parts = rest.rsplit(":", n_ports)  # the host may hold colons (IPv6)
    if len(parts) != n_ports + 1 or not parts[0]:
        raise ConfigError(usage)
    host = _check_host(parts[0], key)
    if scheme == "fg":
        return LinkSpec(scheme, host, _port(key, "FDM_PORT", parts[1]),
                        _port(key, "CTRLS_PORT", parts[2]))
    return LinkSpec(scheme, host, 0, _port(key, "PORT", parts[1]))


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
    plausibility: Plausibility = field(default_factory=Plausibility)
    """Range and rate limits of a link's flight data (``loader_rt.flight.plausibility``)."""
    owns_trim: bool = False
    """The loader owns pitch trim (a trim switch on its grip): the link writes the
    simulator's elevator trim. False: the simulator's own trim is never written."""
    rref_rate_hz: int = 60
    """X-Plane: the rate asked of every RREF subscription."""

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
        if not isinstance(self.plausibility, Plausibility):
            raise ConfigError("flight.plausibility must be a table")
        if not isinstance(self.owns_trim, bool):
            raise ConfigError(f"flight.owns_trim must be true or false, got {self.owns_trim!r}")
        if self.owns_trim and "elevator" not in self.controls:
            raise ConfigError("flight.owns_trim needs an axis driving the elevator")
        if (isinstance(self.rref_rate_hz, bool) or not isinstance(self.rref_rate_hz, int)
                or not 1 <= self.rref_rate_hz <= 1000):
            raise ConfigError(
                f"flight.rref_rate_hz must be an integer in 1..1000, got {self.rref_rate_hz!r}")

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

    @property
    def controls(self) -> tuple[str, ...]:
        """The surfaces this profile owns, in the fixed order of the wire formats
        (elevator, aileron, rudder)."""
        owned = {m.control for m in self.axes}
        return tuple(c for c in CONTROLS if c in owned)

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
        "trim_follow_s", "substep_rate_hz", "stale_after_frames", "fade_after_s", "fade_s",
        "plausibility", "owns_trim", "rref_rate_hz"}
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


_NUMBERS = ("altitude_ft", "airspeed_kts", "trim_follow_s", "substep_rate_hz",
            "fade_after_s", "fade_s")
_TEXTS = ("aircraft", "link")
_INTEGERS = ("stale_after_frames", "rref_rate_hz")


def flight_config_from_dict(data: dict[str, Any]) -> FlightConfig:
    """Build and validate a :class:`FlightConfig` from the ``[flight]`` TOML table."""
    if not isinstance(data, dict):
        raise ConfigError("flight must be a table")
    check_keys("flight", data, _TOP)
    kwargs = _scalars(data)
    if "owns_trim" in data:
        kwargs["owns_trim"] = data["owns_trim"]
    if "plausibility" in data:
        kwargs["plausibility"] = plausibility_from_dict(data["plausibility"])
    if "bob_weight" in data:
        kwargs["bob_weight"] = _bob_weight(data["bob_weight"])
    if "axes" in data:
        kwargs["axes"] = _axis_mappings(data["axes"])
    return FlightConfig(**kwargs)


def _scalars(data: dict[str, Any]) -> dict[str, Any]:
    """The numbers, texts and integers of ``[flight]`` that are given, type-checked."""
    kwargs: dict[str, Any] = {key: number(f"flight.{key}", data[key])
                              for key in _NUMBERS if key in data}
    for key in _TEXTS:
        if key in data:
            if not isinstance(data[key], str):
                raise ConfigError(f"flight.{key} must be a string, got {data[key]!r}")
            kwargs[key] = data[key]
    for key in _INTEGERS:
        if key in data:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"flight.{key} must be an integer, got {v!r}")
            kwargs[key] = v
    return kwargs


def _bob_weight(value: Any) -> BobWeightMode:
    try:
        return BobWeightMode(str(value).lower())
    except ValueError:
        raise ConfigError(
            f"flight.bob_weight must be 'total' or 'manoeuvre', got {value!r}"
        ) from None


def _axis_mappings(tables: Any) -> tuple[AxisMapping, ...]:
    """The ``[flight.axes.<pitch|roll|yaw>]`` tables, sorted by axis."""
    if not isinstance(tables, dict):
        raise ConfigError("flight.axes must be a table of [flight.axes.<pitch|roll|yaw>]")
    axes = [_axis_mapping(axis, where, values)
            for axis, where, values in axis_tables("flight.axes", tables, _AXIS)]
    return tuple(sorted(axes, key=lambda m: m.axis))


def _axis_mapping(axis: Axis, where: str, values: dict[str, Any]) -> AxisMapping:
    sign = values.get("sign", DEFAULT_SIGN[axis])
    if isinstance(sign, bool) or not isinstance(sign, int | float) or sign not in (1, -1):
        raise ConfigError(f"{where}.sign must be 1 or -1, got {sign!r}")
    extra: dict[str, Any] = {}
    if "travel_m" in values:  # else AxisMapping's default
        extra["travel_m"] = number(f"{where}.travel_m", values["travel_m"])
    if "schedule" in values:
        extra["schedule"] = schedule_from_dict(values["schedule"], where=f"{where}.schedule")
    return AxisMapping(axis=axis, control=str(values.get("control", DEFAULT_CONTROL[axis])),
                       sign=int(sign), **extra)
