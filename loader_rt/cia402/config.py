"""The ``[cia402]`` section of a profile (``[loader] protocol = "cia402"``), validated
once against the rest of the profile, before anything opens.

::

    [cia402]                         # shared (all optional)
    host_node_id = 127               # the host's heartbeat is 0x700 + this, every frame

    [cia402.axes.pitch]
    node_id = 1                      # 1..127, unique (and not the host's)
    metres_per_turn = 0.05           # grip travel per motor turn (arm and gearing)
    direction = 1                    # +1 / -1: motor turns positive when the stick moves +x
    metres_per_increment = 4.76837158203125e-08   # 0x6064's unit (0.05 m / 2^20)
    velocity_m_per_s_per_unit = 4.76837158203125e-08  # 0x606C's unit (here increments/s)
    rated_torque_mnm = 1000          # 0x6076 motor rated torque [mNm]
    max_torque_permille = 4000       # 0x6072 [per mille of rated torque]
    heartbeat_ms = 10                # the drive's heartbeat (0x1017)
    consumer_time_ms = 100           # 0x1016: the host's heartbeat missing this long ...
    abort_connection = "quick_stop"  # ... 0x6007: quick_stop, disable_voltage or fault

The feel computer closes the loop on these drives (they take a torque set-point): the
profile's mode is ``legacy`` or ``compensated``; ``gradient`` is refused (CiA 402 has no
standard objects for K, b and x0). Every refusal is one
:class:`~loader_rt.errors.ConfigError` line naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from loader_rt.cia402.objects import NODE_IDS, AbortConnection
from loader_rt.cia402.units import INT16, DriveUnits
from loader_rt.config import (
    AxisConfig,
    Profile,
    axis_tables,
    check_keys,
    integer,
    number,
    state_period_s,
)
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode

HOST_NODE_ID = 127
"""The host's default node id: its heartbeat is ``0x700 + 127``."""


@dataclass(frozen=True, slots=True)
class Cia402Axis:
    """One axis's drive (see the module docstring for the keys)."""

    axis: Axis
    node_id: int
    units: DriveUnits
    max_torque_permille: int
    heartbeat_ms: int
    consumer_time_ms: int
    abort_connection: AbortConnection

    @property
    def max_force_n(self) -> float:
        """The largest loader force 0x6072 lets the drive apply."""
        return abs(self.units.force_n(self.max_torque_permille))


@dataclass(frozen=True, slots=True)
class Cia402Config:
    """The CiA 402 section of a profile, every axis's drive."""

    axes: Mapping[Axis, Cia402Axis]
    host_node_id: int


_AXIS_KEYS = {"node_id", "metres_per_turn", "direction", "metres_per_increment",
              "velocity_m_per_s_per_unit", "rated_torque_mnm", "max_torque_permille",
              "heartbeat_ms", "consumer_time_ms", "abort_connection"}
_REQUIRED = ("node_id", "metres_per_turn", "metres_per_increment", "rated_torque_mnm",
             "max_torque_permille", "consumer_time_ms")


def _factor(where: str, value: Any) -> float:
    v = number(where, value)
    if not math.isfinite(v) or not 0.0 < v <= 1.0:
        raise ConfigError(f"{where} must be in (0, 1] metres, got {value!r}")
    return v


def cia402_config(profile: Profile) -> Cia402Config:
    """The validated CiA 402 section of ``profile`` (``ConfigError``, one line, if bad)."""
    if profile.loader.protocol != "cia402":
        raise ConfigError(f"profile {profile.name!r} does not use the CiA 402 protocol "
                          "([loader] protocol = \"cia402\")")
    if profile.mode is CommandMode.GRADIENT and not profile.compensated:
        raise ConfigError("mode 'gradient' is not supported with protocol \"cia402\": CiA 402 "
                          "drives take a torque set-point and have no standard objects for K, "
                          "b and x0 (use mode 'legacy' or 'compensated')")
    _check_frames(profile)
    data = dict(profile.cia402)
    check_keys("cia402", data, {"host_node_id", "axes"})
    host = integer("cia402.host_node_id", data.get("host_node_id", HOST_NODE_ID),
                NODE_IDS.start, NODE_IDS.stop - 1)
    tables = data.get("axes")
    if not isinstance(tables, dict) or not tables:
        raise ConfigError("[cia402.axes.<pitch|roll|yaw>] tables are required with protocol "
                          "\"cia402\" (node_id, metres_per_turn ... per axis)")
    axes: dict[Axis, Cia402Axis] = {}
    nodes: dict[int, str] = {host: "the host"}
    for axis, where, values in axis_tables("cia402.axes", tables, _AXIS_KEYS):
        try:
            ax_cfg = profile.axis(axis)
        except ConfigError:
            raise ConfigError(f"{where}: the profile has no axis {axis.label!r} "
                              f"([axes.{axis.label}])") from None
        drive = _axis(profile, ax_cfg, where, values)
        if drive.node_id in nodes:
            raise ConfigError(f"{where}.node_id {drive.node_id} is already "
                              f"{nodes[drive.node_id]}'s: every node needs its own id")
        nodes[drive.node_id] = where
        axes[axis] = drive
    for a in profile.axes:
        if a.axis not in axes:
            raise ConfigError(f"[cia402.axes.{a.axis.label}] is required: axis "
                              f"{a.axis.label!r} has no drive")
    return Cia402Config(axes, host)


def _check_frames(profile: Profile) -> None:
    """One SYNC a frame: the drive's TPDOs are the loop's states, once a frame."""
    t, state_s = profile.period_s, state_period_s(profile)
    if abs(state_s - t) > 1e-9:
        raise ConfigError(f"loader.state_period_s must be the frame period {t:g} s with "
                          f"protocol \"cia402\" (the drive samples its TPDOs on the frame's "
                          f"SYNC), got a state every {state_s * 1e3:g} ms")


def _axis(profile: Profile, a: AxisConfig, where: str, v: dict[str, Any]) -> Cia402Axis:
    for key in _REQUIRED:
        if key not in v:
            raise ConfigError(f"{where}.{key} is required")
    node = integer(f"{where}.node_id", v["node_id"], NODE_IDS.start, NODE_IDS.stop - 1)
    s = _factor(f"{where}.metres_per_turn", v["metres_per_turn"])
    direction = v.get("direction", 1)
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ConfigError(f"{where}.direction must be 1 or -1, got {direction!r}")
    inc = _factor(f"{where}.metres_per_increment", v["metres_per_increment"])
    vel = _factor(f"{where}.velocity_m_per_s_per_unit", v.get("velocity_m_per_s_per_unit", inc))
    rated = integer(f"{where}.rated_torque_mnm", v["rated_torque_mnm"], 1, 1_000_000)
    max_pm = integer(f"{where}.max_torque_permille", v["max_torque_permille"], 1, INT16[1])
    hb = integer(f"{where}.heartbeat_ms", v.get("heartbeat_ms", 10), 1, 0xFFFF)
    consumer = integer(f"{where}.consumer_time_ms", v["consumer_time_ms"], 1, 0xFFFF)
    text = v.get("abort_connection", "quick_stop")
    choices = {c.name.lower(): c for c in AbortConnection if c is not AbortConnection.NO_ACTION}
    if text not in choices:
        raise ConfigError(f"{where}.abort_connection must be one of {', '.join(choices)} "
                          f"(0x6007: what the drive does when the host's heartbeat stops), "
                          f"got {text!r}")
    drive = Cia402Axis(a.axis, node, DriveUnits(inc, vel, s, direction, rated), max_pm, hb,
                       consumer, choices[text])
    _check_timing(profile, where, hb, consumer)
    if a.force_limit_n > drive.max_force_n + 1e-9:
        raise ConfigError(
            f"{where}: axes.{a.axis.label}.force_limit_n {a.force_limit_n:g} N is "
            f"{drive.units.permille_of_torque(abs(drive.units.scale.torque(a.force_limit_n))):.0f}"
            f" per mille of the rated torque {rated} mNm at {s:g} m/turn, beyond "
            f"max_torque_permille {max_pm} (0x6072): lower metres_per_turn or force_limit_n")
    return drive


def _check_timing(profile: Profile, where: str, hb_ms: int, consumer_ms: int) -> None:
    """The drive's heartbeat against the loop's timeout, its consumer time against the
    host's heartbeat (once a frame) and the profile's bound on the loader's watchdog."""
    t = profile.period_s
    if hb_ms * 1e-3 > profile.state_timeout_s / 2 + 1e-12:
        raise ConfigError(f"{where}.heartbeat_ms {hb_ms} must be at most half of "
                          f"state_timeout_s ({profile.state_timeout_s * 1e3:g} ms): a lost "
                          "heartbeat must not make the axis stale, a silent drive must")
    if consumer_ms * 1e-3 < 2 * t - 1e-12:
        raise ConfigError(f"{where}.consumer_time_ms {consumer_ms} must be at least two frames "
                          f"({2 * t * 1e3:g} ms): the host's heartbeat goes out once a frame")
    bound = profile.loader.watchdog_timeout_s
    if consumer_ms * 1e-3 > bound + 1e-12:
        raise ConfigError(f"{where}.consumer_time_ms {consumer_ms} is longer than the "
                          f"profile's bound loader.watchdog_timeout_s {bound:g} s")


__all__ = ["HOST_NODE_ID", "Cia402Axis", "Cia402Config", "cia402_config"]
