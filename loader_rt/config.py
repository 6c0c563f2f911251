"""Frozen, validated configuration, loaded once from TOML.

A profile describes the feel of each axis, the loader hardware and the bus.
Built-in profiles live in ``loader_rt/profiles/*.toml`` (package data);
``load_profile(name)`` reads one, ``load_config(path)`` reads a user file.
Every value is checked here, before anything engages: a bad value raises
:class:`~loader_rt.errors.ConfigError` naming the key.

Units are SI and the unit is in each key's name.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode


@dataclass(frozen=True)
class AxisConfig:
    """Feel and loader-hardware parameters of one axis (brief sections 1, 3, 7)."""

    axis: Axis
    mass_kg: float
    """Stick mass ``m``."""
    hardware_damping_n_s_per_m: float
    """Loader's own (analog) damping ``b``."""
    gradient_n_per_m: float
    """Spring gradient ``K``."""
    gradient_table: tuple[tuple[float, float], ...] = ()
    """Optional nonlinear spring: ``(position_m, force_n)`` points, increasing in
    position. When given, it replaces ``K x`` in the feel computer."""
    software_damping_n_s_per_m: float = 0.0
    """Digitally computed damping ``b1``."""
    bob_weight_n_per_g: float = 0.0
    """Bob weight ``K_b`` (force per g of normal acceleration)."""
    nz_c1_g: float = 1.0
    """``C1`` in ``n_z ~ C1 + C2 delta_e``."""
    nz_c2_g_per_rad: float = 1.1
    """``C2`` in ``n_z ~ C1 + C2 delta_e`` (the paper's 1.1 g/rad)."""
    gearing_rad_per_m: float = 3.2808
    """Elevator gearing ``K2``."""
    actuator_lag_s: float = 0.0
    """Elevator actuator lag ``tau``; 0 means no lag."""
    zeta: float = 0.7
    """Target damping ratio for gradient-mode damping."""
    force_limit_n: float = 500.0
    slew_limit_n_per_s: float = math.inf
    travel_m: float = 0.15
    """Electrical stops at +/- travel."""
    stop_gradient_n_per_m: float = 100_000.0
    friction_n: float = 0.0
    """Coulomb friction once moving."""
    breakout_n: float = 0.0
    """Static friction to overcome before the stick moves."""
    dead_band_m: float = 0.0

    @property
    def bob_weight_n_per_rad(self) -> float:
        """``K1 = K_b C2``: the dynamic bob-weight gain on ``delta_e``."""
        return self.bob_weight_n_per_g * self.nz_c2_g_per_rad

    @property
    def omega_c_rad_per_s(self) -> float:
        """Continuous natural frequency ``sqrt((K + K1 K2) / m)`` (brief section 3)."""
        k_total = self.gradient_n_per_m + self.bob_weight_n_per_rad * self.gearing_rad_per_m
        return math.sqrt(k_total / self.mass_kg)


@dataclass(frozen=True)
class LoaderConfig:
    """The loader (real or virtual) as the feel computer expects it."""

    sample_period_s: float = 0.001
    """Period of the loader's state frames."""
    inner_rate_hz: float = 10_000.0
    """Rate of the loader's inner servo loop (gradient mode, friction, stops)."""
    ideal_continuous: bool = False
    """Gradient mode evaluated exactly (closed form) instead of at ``inner_rate_hz``."""
    transport_delay_s: float = 0.0
    watchdog_timeout_s: float = 0.1
    e2e_failure_limit: int = 5
    fade_in_s: float = 0.2
    safe_gradient_n_per_m: float = 300.0
    safe_damping_n_s_per_m: float = 150.0
    max_gradient_n_per_m: float = 20_000.0
    """Plausibility (loader side): a gradient command above this is rejected."""
    max_damping_n_s_per_m: float = 2_000.0
    """Plausibility: a damping command above this is rejected."""
    command_step_limit_n: float = 200.0
    """Plausibility: a command whose force at the present stick state differs from the
    force being rendered by more than this is rejected (no stick slams on one frame)."""
    implausible_limit: int = 3
    """Consecutive implausible commands that latch the loader's fault."""


@dataclass(frozen=True)
class SupervisionSettings:
    """How the feel computer supervises each axis (``loader_rt.feel.supervision``)."""

    engage_timeout_s: float = 0.5
    """The loader must report engaged in the commanded mode within this of ENGAGE."""
    engage_retry_s: float = 0.1
    """ENGAGE is re-sent this often until the loader confirms."""
    mode_confirm_s: float = 0.2
    """The loader must report a newly commanded mode within this."""
    recover_hold_s: float = 1.0
    """Healthy loader state needed before an automatic recovery attempt."""
    rearm_attempts: int = 3
    """Automatic recovery attempts (re-arm or re-engage) before an operator is needed."""
    rearm_backoff: float = 2.0
    """Each attempt waits this many times longer than the previous one."""
    rearm_at_startup: bool = False
    """Re-arm a loader found latched at start-up without an operator (off: SIGUSR1 needed)."""
    attempts_reset_s: float = 60.0
    """Recovery attempts are forgiven after this long RUNNING."""
    max_rx_frames_per_frame: int = 512
    """Frames read from the bus in one frame at most (flood control)."""


@dataclass(frozen=True)
class BusConfig:
    """How to open the CAN bus. Opened exactly as given (no python-can config files)."""

    interface: str = "virtual"
    channel: str = "loader-rt"
    bitrate: int = 1_000_000
    fd: bool = False
    kwargs: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Profile:
    """A complete, validated configuration of the feel computer and its loader."""

    name: str
    description: str
    period_s: float
    """Feel-computer frame period ``T``."""
    mode: CommandMode
    axes: tuple[AxisConfig, ...]
    loader: LoaderConfig = field(default_factory=LoaderConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    fade_out_s: float = 0.5
    state_timeout_s: float = 0.05
    """Loader state older than this is lost: the feel computer sends the safe command."""
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)
    flight: tuple[tuple[str, Any], ...] = field(default=(), compare=False)
    """The ``[flight]`` table as read (nested tables as dicts): parsed and validated by
    ``loader_rt.flight.config.flight_config_from_dict`` before anything engages."""
    compensated: bool = False
    """Legacy wire mode (``ForceCmd``) with the compensated force law of
    ``loader_rt.feel.compensated`` (TOML and CLI: ``mode = "compensated"``)."""

    @property
    def feel_mode(self) -> str:
        """``legacy``, ``gradient`` or ``compensated``: the law the feel computer runs."""
        return "compensated" if self.compensated else self.mode.name.lower()

    def axis(self, axis: Axis) -> AxisConfig:
        """The configuration of ``axis``; ``ConfigError`` if the profile lacks it."""
        for a in self.axes:
            if a.axis is axis:
                return a
        raise ConfigError(f"profile {self.name!r} has no axis {axis.label!r}")

    def replace(self, **changes: Any) -> Profile:
        """A validated copy with top-level fields changed."""
        return validate(dataclasses.replace(self, **changes))

    def replace_axes(self, **changes: Any) -> Profile:
        """A validated copy with the same fields changed on every axis."""
        axes = tuple(dataclasses.replace(a, **changes) for a in self.axes)
        return validate(dataclasses.replace(self, axes=axes))


# --------------------------------------------------------------------------- validation


def _positive(where: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{where} must be a positive number, got {value!r}")


def _non_negative(where: str, value: float, *, allow_inf: bool = False) -> None:
    ok = isinstance(value, int | float) and not math.isnan(value) and value >= 0
    if ok and not allow_inf and math.isinf(value):
        ok = False
    if not ok:
        raise ConfigError(f"{where} must be a non-negative number, got {value!r}")


def _validate_axis(a: AxisConfig, where: str) -> None:
    _positive(f"{where}.mass_kg", a.mass_kg)
    _non_negative(f"{where}.hardware_damping_n_s_per_m", a.hardware_damping_n_s_per_m)
    _non_negative(f"{where}.gradient_n_per_m", a.gradient_n_per_m)
    _non_negative(f"{where}.software_damping_n_s_per_m", a.software_damping_n_s_per_m)
    _non_negative(f"{where}.bob_weight_n_per_g", a.bob_weight_n_per_g)
    _non_negative(f"{where}.nz_c2_g_per_rad", a.nz_c2_g_per_rad)
    _non_negative(f"{where}.gearing_rad_per_m", a.gearing_rad_per_m)
    _non_negative(f"{where}.actuator_lag_s", a.actuator_lag_s)
    if not math.isfinite(a.nz_c1_g):
        raise ConfigError(f"{where}.nz_c1_g must be finite, got {a.nz_c1_g!r}")
    if not (0 < a.zeta < 2):
        raise ConfigError(f"{where}.zeta must be in (0, 2), got {a.zeta!r}")
    _positive(f"{where}.force_limit_n", a.force_limit_n)
    if not (a.slew_limit_n_per_s > 0):
        raise ConfigError(f"{where}.slew_limit_n_per_s must be positive (inf = off)")
    _positive(f"{where}.travel_m", a.travel_m)
    _non_negative(f"{where}.stop_gradient_n_per_m", a.stop_gradient_n_per_m)
    _non_negative(f"{where}.friction_n", a.friction_n)
    _non_negative(f"{where}.breakout_n", a.breakout_n)
    if a.breakout_n and a.breakout_n < a.friction_n:
        raise ConfigError(f"{where}.breakout_n must be >= friction_n (or 0 for none)")
    _non_negative(f"{where}.dead_band_m", a.dead_band_m)
    if a.dead_band_m >= a.travel_m:
        raise ConfigError(f"{where}.dead_band_m must be smaller than travel_m")
    if a.gradient_table:
        xs = [p[0] for p in a.gradient_table]
        if len(xs) < 2 or any(b <= a_ for a_, b in itertools.pairwise(xs)):
            raise ConfigError(
                f"{where}.gradient_table needs at least two points with increasing position"
            )


def validate(profile: Profile) -> Profile:
    """Check every value of ``profile``; return it unchanged or raise ``ConfigError``."""
    _positive("period_s", profile.period_s)
    if profile.period_s > 1.0:
        raise ConfigError(f"period_s must be at most 1 s, got {profile.period_s!r}")
    if not profile.axes:
        raise ConfigError("a profile needs at least one axis")
    seen: set[Axis] = set()
    for a in profile.axes:
        if a.axis in seen:
            raise ConfigError(f"axis {a.axis.label!r} is configured twice")
        seen.add(a.axis)
        _validate_axis(a, f"axes.{a.axis.label}")
    lc = profile.loader
    _positive("loader.sample_period_s", lc.sample_period_s)
    if lc.sample_period_s > profile.period_s:
        raise ConfigError("loader.sample_period_s must not exceed the frame period period_s")
    _positive("loader.inner_rate_hz", lc.inner_rate_hz)
    _non_negative("loader.transport_delay_s", lc.transport_delay_s)
    _positive("loader.watchdog_timeout_s", lc.watchdog_timeout_s)
    if lc.e2e_failure_limit < 1:
        raise ConfigError("loader.e2e_failure_limit must be at least 1")
    _non_negative("loader.fade_in_s", lc.fade_in_s)
    _non_negative("loader.safe_gradient_n_per_m", lc.safe_gradient_n_per_m)
    _non_negative("loader.safe_damping_n_s_per_m", lc.safe_damping_n_s_per_m)
    _non_negative("loader.max_gradient_n_per_m", lc.max_gradient_n_per_m)
    _non_negative("loader.max_damping_n_s_per_m", lc.max_damping_n_s_per_m)
    _positive("loader.command_step_limit_n", lc.command_step_limit_n)
    if lc.implausible_limit < 1:
        raise ConfigError("loader.implausible_limit must be at least 1")
    if lc.safe_gradient_n_per_m > lc.max_gradient_n_per_m:
        raise ConfigError("loader.safe_gradient_n_per_m must not exceed max_gradient_n_per_m")
    if lc.safe_damping_n_s_per_m > lc.max_damping_n_s_per_m:
        raise ConfigError("loader.safe_damping_n_s_per_m must not exceed max_damping_n_s_per_m")
    sv = profile.supervision
    _positive("supervision.engage_timeout_s", sv.engage_timeout_s)
    _positive("supervision.engage_retry_s", sv.engage_retry_s)
    _non_negative("supervision.mode_confirm_s", sv.mode_confirm_s)
    _non_negative("supervision.recover_hold_s", sv.recover_hold_s)
    if not (isinstance(sv.rearm_attempts, int) and 0 <= sv.rearm_attempts <= 100):
        raise ConfigError("supervision.rearm_attempts must be an integer 0..100")
    if not (isinstance(sv.rearm_backoff, int | float) and 1.0 <= sv.rearm_backoff <= 10.0):
        raise ConfigError("supervision.rearm_backoff must be 1..10")
    _positive("supervision.attempts_reset_s", sv.attempts_reset_s)
    if not (isinstance(sv.max_rx_frames_per_frame, int) and 8 <= sv.max_rx_frames_per_frame
            <= 100_000):
        raise ConfigError("supervision.max_rx_frames_per_frame must be an integer 8..100000")
    if profile.compensated and profile.mode is not CommandMode.LEGACY:
        raise ConfigError("the compensated law streams legacy force commands (mode legacy)")
    _non_negative("fade_out_s", profile.fade_out_s)
    _positive("state_timeout_s", profile.state_timeout_s)
    if not profile.bus.interface:
        raise ConfigError("bus.interface must be set (e.g. 'socketcan', 'virtual', 'remote')")
    _positive("bus.bitrate", profile.bus.bitrate)
    return profile


# --------------------------------------------------------------------------- loading

_AXIS_FIELDS = {f.name for f in dataclasses.fields(AxisConfig)} - {"axis"}
_LOADER_FIELDS = {f.name for f in dataclasses.fields(LoaderConfig)}
_BUS_FIELDS = {f.name for f in dataclasses.fields(BusConfig)}
_SUPERVISION_FIELDS = {f.name for f in dataclasses.fields(SupervisionSettings)}
_TOP_FIELDS = {"name", "description", "period_s", "mode", "axes", "loader", "bus",
               "fade_out_s", "state_timeout_s", "supervision", "flight"}


def _check_keys(where: str, given: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})"
        )


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    return float(value)


def from_dict(data: dict[str, Any], *, default_name: str = "config") -> Profile:
    """Build and validate a :class:`Profile` from parsed TOML."""
    _check_keys("top level", data, _TOP_FIELDS)
    if "period_s" not in data:
        raise ConfigError("period_s is required (the feel-computer frame period)")
    mode_text = str(data.get("mode", "legacy"))
    compensated = mode_text.lower() == "compensated"
    try:
        mode = CommandMode.LEGACY if compensated else CommandMode[mode_text.upper()]
    except KeyError:
        raise ConfigError(f"mode must be 'legacy', 'gradient' or 'compensated', "
                          f"got {mode_text!r}") from None
    axes_data = data.get("axes")
    if not isinstance(axes_data, dict) or not axes_data:
        raise ConfigError("[axes.<pitch|roll|yaw>] tables are required")
    axes = []
    for label, values in axes_data.items():
        try:
            axis = Axis.parse(label)
        except ValueError as err:
            raise ConfigError(f"axes: {err}") from None
        where = f"axes.{label}"
        if not isinstance(values, dict):
            raise ConfigError(f"{where} must be a table")
        _check_keys(where, values, _AXIS_FIELDS)
        for required in ("mass_kg", "hardware_damping_n_s_per_m", "gradient_n_per_m"):
            if required not in values:
                raise ConfigError(f"{where}.{required} is required")
        kwargs: dict[str, Any] = {}
        for key, value in values.items():
            if key == "gradient_table":
                try:
                    kwargs[key] = tuple((float(p[0]), float(p[1])) for p in value)
                except (TypeError, ValueError, IndexError):
                    raise ConfigError(
                        f"{where}.gradient_table must be a list of [position_m, force_n] pairs"
                    ) from None
            else:
                kwargs[key] = _number(f"{where}.{key}", value)
        axes.append(AxisConfig(axis=axis, **kwargs))
    loader_data = data.get("loader", {})
    _check_keys("loader", loader_data, _LOADER_FIELDS)
    loader_kwargs: dict[str, Any] = {}
    for key, value in loader_data.items():
        if key == "ideal_continuous":
            loader_kwargs[key] = bool(value)
        elif key in ("e2e_failure_limit", "implausible_limit"):
            loader_kwargs[key] = int(value)
        else:
            loader_kwargs[key] = _number(f"loader.{key}", value)
    sup_data = data.get("supervision", {})
    if not isinstance(sup_data, dict):
        raise ConfigError("supervision must be a table")
    _check_keys("supervision", sup_data, _SUPERVISION_FIELDS)
    sup_kwargs: dict[str, Any] = {}
    for key, value in sup_data.items():
        if key == "rearm_at_startup":
            if not isinstance(value, bool):
                raise ConfigError(f"supervision.{key} must be true or false, got {value!r}")
            sup_kwargs[key] = value
        elif key in ("rearm_attempts", "max_rx_frames_per_frame"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"supervision.{key} must be an integer, got {value!r}")
            sup_kwargs[key] = value
        else:
            sup_kwargs[key] = _number(f"supervision.{key}", value)
    bus_data = dict(data.get("bus", {}))
    _check_keys("bus", bus_data, _BUS_FIELDS)
    if "kwargs" in bus_data:
        bus_data["kwargs"] = tuple(sorted(dict(bus_data["kwargs"]).items()))
    profile = Profile(
        name=str(data.get("name", default_name)),
        description=str(data.get("description", "")),
        period_s=_number("period_s", data["period_s"]),
        mode=mode,
        axes=tuple(sorted(axes, key=lambda a: a.axis)),
        loader=LoaderConfig(**loader_kwargs),
        bus=BusConfig(**bus_data),
        fade_out_s=_number("fade_out_s", data.get("fade_out_s", 0.5)),
        state_timeout_s=_number("state_timeout_s", data.get("state_timeout_s", 0.05)),
        supervision=SupervisionSettings(**sup_kwargs),
        compensated=compensated,
        flight=_flight_table(data.get("flight")),
    )
    return validate(profile)


def _flight_table(value: Any) -> tuple[tuple[str, Any], ...]:
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise ConfigError("flight must be a table ([flight])")
    return tuple(value.items())


def profile_names() -> list[str]:
    """Names of the built-in profiles."""
    folder = resources.files("loader_rt.profiles")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_profile(name: str) -> Profile:
    """A built-in profile by name; ``ConfigError`` listing the choices if unknown."""
    if name not in profile_names():
        raise ConfigError(
            f"unknown profile {name!r} (built-in: {', '.join(profile_names())})"
        )
    text = resources.files("loader_rt.profiles").joinpath(f"{name}.toml").read_text("utf-8")
    return _parse(text, where=f"profile {name}", default_name=name)


def load_config(path: str | Path) -> Profile:
    """A profile from a TOML file; ``ConfigError`` if unreadable or invalid."""
    p = Path(path)
    try:
        text = p.read_text("utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read config {str(p)!r}: {err.strerror}") from err
    return _parse(text, where=str(p), default_name=p.stem)


def _parse(text: str, *, where: str, default_name: str) -> Profile:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where}: invalid TOML: {err}") from err
    try:
        return from_dict(data, default_name=default_name)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
