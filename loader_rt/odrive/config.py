"""The ``[odrive]`` section of a profile (``[loader] protocol = "odrive"``), validated
once against the rest of the profile, before anything opens.

::

    [odrive]                       # shared by the axes (all optional)
    b_min_n_s_per_m = 1.0          # a law with K > 0 needs at least this damping
    v_max_m_per_s = 1.0            # the fastest stick (vel_limit's margin)
    vel_limit_margin = 1.25

    [odrive.axes.pitch]
    node_id = 0                    # 0..63, unique
    firmware = "0.6"               # or "0.5" (the Heartbeat differs)
    metres_per_turn = 0.05         # grip travel per motor turn (arm and gearing)
    direction = 1                  # +1 / -1: motor turns positive when the stick moves +x
    zero_turns = 0.0               # motor position [turn] with the stick centred
    torque_constant_nm_per_a = 0.083
    current_limit_a = 60.0
    encoder_msg_rate_ms = 1        # the drive's Get_Encoder_Estimates period; 0: RTR per frame
    torque_msg_rate_ms = 0         # Get_Torques (0.6): 0 none, else = encoder_msg_rate_ms
    heartbeat_msg_rate_ms = 10
    enable_watchdog = true         # declared: set over USB (README, bring-up)
    watchdog_timeout_s = 0.1       # declared; at most loader.watchdog_timeout_s
    watchdog_sdo_ids = [0, 0]      # 0.6: endpoint ids of enable_watchdog and
                                   # watchdog_timeout to read back at start-up (optional)
    drive_damping = true           # hardware_damping_n_s_per_m is the drive's vel_gain
    vel_limit_max_turns_per_s = 200.0

Every refusal is one :class:`~loader_rt.errors.ConfigError` line naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from loader_rt.config import (
    AxisConfig,
    Profile,
    axis_tables,
    check_keys,
    flag,
    in_range,
    integer,
    number,
    state_period_s,
)
from loader_rt.errors import ConfigError
from loader_rt.feel.computer import FeelParams, FeelState, step
from loader_rt.messages import Axis, CommandMode
from loader_rt.odrive.law import (
    B_MIN_N_S_PER_M,
    VEL_LIMIT_MARGIN,
    DriveScale,
    required_vel_limit,
)
from loader_rt.odrive.protocol import NODE_IDS, TORQUE_FF_MAX_NM, Firmware


@dataclass(frozen=True, slots=True)
class OdriveAxis:
    """One axis's drive (see the module docstring for the keys)."""

    axis: Axis
    node_id: int
    firmware: Firmware
    scale: DriveScale
    torque_constant_nm_per_a: float
    current_limit_a: float
    encoder_msg_rate_ms: int
    torque_msg_rate_ms: int
    heartbeat_msg_rate_ms: int
    enable_watchdog: bool
    watchdog_timeout_s: float
    watchdog_sdo_ids: tuple[int, int] | None
    drive_damping: bool
    vel_limit_max_turns_per_s: float
    vel_limit_turns_per_s: float
    """The ``vel_limit`` the link sets at start-up (:func:`required_vel_limit` of the
    stiffest law the profile renders)."""
    hardware_damping_n_s_per_m: float
    """Added to every law's b when ``drive_damping`` (the drive is the loader's damper)."""

    @property
    def torque_limit_nm(self) -> float:
        """What the drive can apply: its current limit times the torque constant, and at
        most what Set_Input_Pos's Torque_FF can carry."""
        return min(self.current_limit_a * self.torque_constant_nm_per_a, TORQUE_FF_MAX_NM)

    @property
    def rtr(self) -> bool:
        """Estimates requested by an RTR every frame (no cyclic message configured)."""
        return self.encoder_msg_rate_ms == 0

    @property
    def torque_readback(self) -> bool:
        return self.torque_msg_rate_ms > 0


@dataclass(frozen=True, slots=True)
class OdriveConfig:
    """The ODrive section of a profile, every axis's drive."""

    axes: Mapping[Axis, OdriveAxis]
    b_min_n_s_per_m: float
    v_max_m_per_s: float
    vel_limit_margin: float


_SHARED = {"b_min_n_s_per_m": (0.0, 1e5), "v_max_m_per_s": (0.0, 50.0),
           "vel_limit_margin": (1.0, 10.0)}
_AXIS_KEYS = {"node_id", "firmware", "metres_per_turn", "direction", "zero_turns",
              "torque_constant_nm_per_a", "current_limit_a", "encoder_msg_rate_ms",
              "torque_msg_rate_ms", "heartbeat_msg_rate_ms", "enable_watchdog",
              "watchdog_timeout_s", "watchdog_sdo_ids", "drive_damping",
              "vel_limit_max_turns_per_s"}
_REQUIRED = ("node_id", "metres_per_turn", "torque_constant_nm_per_a", "current_limit_a",
             "enable_watchdog", "watchdog_timeout_s")


def odrive_config(profile: Profile) -> OdriveConfig:
    """The validated ODrive section of ``profile`` (``ConfigError``, one line, if bad)."""
    if profile.loader.protocol != "odrive":
        raise ConfigError(f"profile {profile.name!r} does not use the ODrive protocol "
                          "([loader] protocol = \"odrive\")")
    data = dict(profile.odrive)
    check_keys("odrive", data, {*_SHARED, "axes"})
    shared = {k: in_range(f"odrive.{k}", data[k], lo, hi, lo_open=k != "vel_limit_margin")
              for k, (lo, hi) in _SHARED.items() if k in data}
    b_min = shared.get("b_min_n_s_per_m", B_MIN_N_S_PER_M)
    v_max = shared.get("v_max_m_per_s", 1.0)
    margin = shared.get("vel_limit_margin", VEL_LIMIT_MARGIN)
    tables = data.get("axes")
    if not isinstance(tables, dict) or not tables:
        raise ConfigError("[odrive.axes.<pitch|roll|yaw>] tables are required with "
                          "protocol \"odrive\" (node_id, metres_per_turn ... per axis)")
    axes: dict[Axis, OdriveAxis] = {}
    nodes: dict[int, str] = {}
    for axis, where, values in axis_tables("odrive.axes", tables, _AXIS_KEYS):
        try:
            ax_cfg = profile.axis(axis)
        except ConfigError:
            raise ConfigError(f"{where}: the profile has no axis {axis.label!r} "
                              f"([axes.{axis.label}])") from None
        od = _axis(profile, ax_cfg, where, values, b_min=b_min, v_max=v_max, margin=margin)
        if od.node_id in nodes:
            raise ConfigError(f"{where}.node_id {od.node_id} is already "
                              f"{nodes[od.node_id]}'s: every drive needs its own node id")
        nodes[od.node_id] = where
        axes[axis] = od
    for a in profile.axes:
        if a.axis not in axes:
            raise ConfigError(f"[odrive.axes.{a.axis.label}] is required: axis "
                              f"{a.axis.label!r} has no drive")
    return OdriveConfig(axes, b_min, v_max, margin)


def _axis(profile: Profile, a: AxisConfig, where: str, v: dict[str, Any], *,
          b_min: float, v_max: float, margin: float) -> OdriveAxis:
    for key in _REQUIRED:
        if key not in v:
            raise ConfigError(f"{where}.{key} is required")
    node = integer(f"{where}.node_id", v["node_id"], NODE_IDS.start, NODE_IDS.stop - 1)
    fw_text = v.get("firmware", "0.6")
    try:
        fw = Firmware.parse(fw_text) if isinstance(fw_text, str) else Firmware.parse(repr(fw_text))
    except ValueError as err:
        raise ConfigError(f"{where}.firmware: {err}") from None
    s = in_range(f"{where}.metres_per_turn", v["metres_per_turn"], 0.0, 1.0)
    direction = v.get("direction", 1)
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ConfigError(f"{where}.direction must be 1 or -1, got {direction!r}")
    zero = number(f"{where}.zero_turns", v.get("zero_turns", 0.0))
    if not math.isfinite(zero) or abs(zero) > 1e6:
        raise ConfigError(f"{where}.zero_turns must be finite, within +/- 1e6 turns")
    kt = in_range(f"{where}.torque_constant_nm_per_a", v["torque_constant_nm_per_a"], 0.0, 10.0)
    current = in_range(f"{where}.current_limit_a", v["current_limit_a"], 0.0, 500.0)
    enc = integer(f"{where}.encoder_msg_rate_ms", v.get("encoder_msg_rate_ms", 0), 0, 1000)
    trq = integer(f"{where}.torque_msg_rate_ms", v.get("torque_msg_rate_ms", 0), 0, 1000)
    hb = integer(f"{where}.heartbeat_msg_rate_ms", v.get("heartbeat_msg_rate_ms", 100), 1, 1000)
    wd_on = flag(f"{where}.enable_watchdog", v["enable_watchdog"])
    wd_s = in_range(f"{where}.watchdog_timeout_s", v["watchdog_timeout_s"], 0.0, 10.0)
    sdo = v.get("watchdog_sdo_ids")
    sdo_ids: tuple[int, int] | None = None
    if sdo is not None:
        if not isinstance(sdo, list) or len(sdo) != 2:
            raise ConfigError(f"{where}.watchdog_sdo_ids must be [enable_watchdog id, "
                              f"watchdog_timeout id], got {sdo!r}")
        sdo_ids = (integer(f"{where}.watchdog_sdo_ids", sdo[0], 1, 0xFFFF),
                   integer(f"{where}.watchdog_sdo_ids", sdo[1], 1, 0xFFFF))
    drive_damping = flag(f"{where}.drive_damping", v.get("drive_damping", True))
    vmax_turns = in_range(f"{where}.vel_limit_max_turns_per_s",
                     v.get("vel_limit_max_turns_per_s", 200.0), 0.0, 1e4)
    if fw is Firmware.V0_5 and (trq or sdo_ids is not None):
        raise ConfigError(f"{where}: firmware 0.5 has no Get_Torques and no SDO "
                          "(torque_msg_rate_ms = 0, no watchdog_sdo_ids)")
    _check_rates(profile, where, enc, trq, hb)
    _check_watchdog(profile, where, wd_on, wd_s)
    b_hw = a.hardware_damping_n_s_per_m if drive_damping else 0.0
    od = OdriveAxis(a.axis, node, fw, DriveScale(s, direction, zero), kt, current, enc, trq,
                    hb, wd_on, wd_s, sdo_ids, drive_damping, vmax_turns, 0.0, b_hw)
    return replace(od, vel_limit_turns_per_s=_check_render(
        profile, a, od, where, b_min=b_min, v_max=v_max, margin=margin))


def _check_rates(profile: Profile, where: str, enc: int, trq: int, hb: int) -> None:
    """The drive's word must come at the rates the loop judges it by."""
    t, state_s = profile.period_s, state_period_s(profile)
    stream_s = enc * 1e-3 if enc else t
    if abs(stream_s - state_s) > 1e-9:
        raise ConfigError(
            f"{where}.encoder_msg_rate_ms {enc} is a state every {stream_s * 1e3:g} ms, but "
            f"the loop expects one every {state_s * 1e3:g} ms (loader.state_period_s; "
            "encoder_msg_rate_ms = 0 requests one per frame)")
    if trq and trq != enc:
        raise ConfigError(f"{where}.torque_msg_rate_ms {trq} must be 0 (no read-back) or "
                          f"encoder_msg_rate_ms ({enc}): the force comes with each state")
    if hb * 1e-3 > profile.state_timeout_s / 2 + 1e-12:
        raise ConfigError(f"{where}.heartbeat_msg_rate_ms {hb} must be at most half of "
                          f"state_timeout_s ({profile.state_timeout_s * 1e3:g} ms): a lost "
                          "heartbeat must not make the axis stale, a silent drive must")


def _check_watchdog(profile: Profile, where: str, wd_on: bool, wd_s: float) -> None:
    """The safety case: the drive's own watchdog disarms it when the host dies."""
    t = profile.period_s
    if not wd_on:
        raise ConfigError(f"{where}.enable_watchdog must be true: the drive's watchdog is "
                          "what disarms the stick when this host dies (set it over USB, README)")
    bound = profile.loader.watchdog_timeout_s
    if wd_s > bound + 1e-12:
        raise ConfigError(f"{where}.watchdog_timeout_s {wd_s:g} s is longer than the "
                          f"profile's bound loader.watchdog_timeout_s {bound:g} s")
    if wd_s < 2 * t - 1e-12:
        raise ConfigError(f"{where}.watchdog_timeout_s {wd_s:g} s must be at least two "
                          f"frames ({2 * t:g} s): Set_Input_Pos feeds it once a frame")


def _check_render(profile: Profile, a: AxisConfig, od: OdriveAxis, where: str, *,
                  b_min: float, v_max: float, margin: float) -> float:
    """What the drive can render: the torque range, b_min, the vel_limit (returned)."""
    s, b_hw, t = od.scale.metres_per_turn, od.hardware_damping_n_s_per_m, profile.period_s
    torque = a.force_limit_n * s / (2 * math.pi)
    if torque > od.torque_limit_nm + 1e-12:
        raise ConfigError(
            f"{where}: axes.{a.axis.label}.force_limit_n {a.force_limit_n:g} N is "
            f"{torque:.3g} Nm at {s:g} m/turn, beyond the drive's torque range "
            f"{od.torque_limit_nm:.3g} Nm (current_limit_a x torque_constant_nm_per_a, at most "
            f"{TORQUE_FF_MAX_NM:g} Nm in Torque_FF): lower metres_per_turn or force_limit_n")
    laws = [("the safe law", profile.loader.safe_gradient_n_per_m,
             profile.loader.safe_damping_n_s_per_m + b_hw)]
    if profile.mode is CommandMode.GRADIENT and not profile.compensated:
        k, b = feel_law(a, t)
        laws.append(("the feel law", k, b + b_hw))
    span = 2 * a.travel_m
    need = 0.0
    for what, k, b in laws:
        if k > 0 and b < b_min - 1e-12:
            raise ConfigError(
                f"{where}: {what}'s damping {b:g} N s/m is below b_min_n_s_per_m {b_min:g} "
                f"(K = {k:g} N/m is rendered as pos_gain x vel_gain with vel_gain = b)")
        need = max(need, required_vel_limit(od.scale, k, b, span_m=span, v_max_m_per_s=v_max,
                                            margin=margin))
    if need > od.vel_limit_max_turns_per_s + 1e-12:
        raise ConfigError(
            f"{where}: vel_limit must be at least {need:.3g} turn/s so that it never clips the "
            f"spring ((K/b) x 2 travel + v_max, x {margin:g}), above vel_limit_max_turns_per_s "
            f"{od.vel_limit_max_turns_per_s:g}: raise b, lower K, or a larger metres_per_turn")
    return need


def feel_law(a: AxisConfig, period_s: float) -> tuple[float, float]:
    """The gradient law ``(K, b)`` the feel computer commands for ``a`` with the stick
    centred and still (its own frame, :func:`loader_rt.feel.computer.step`)."""
    _, out = step(FeelParams.from_axis(a, period_s), FeelState(), 0.0, 0.0)
    return out.gradient_n_per_m, out.damping_n_s_per_m


__all__ = ["OdriveAxis", "OdriveConfig", "feel_law", "odrive_config"]
