"""The ``[moteus]`` section of a profile (``[loader] protocol = "moteus"``), validated
once against the rest of the profile, before anything opens.

::

    [moteus]
    source_id = 0                  # the host's id on the bus (0..127; replies come to it)
    resolution = "float"           # "float": every register float32 (48-byte frames), or
                                   # "compact": int32/int16 (32 bytes: three axes at 1 kHz)

    [moteus.axes.pitch]
    id = 1                         # the controller's id.id (1..126), unique
    can_prefix = 0                 # its can.prefix (13 bits)
    metres_per_turn = 0.05         # grip travel per output revolution (arm and gearing)
    direction = 1                  # +1 / -1: the output turns positive when the stick moves +x
    zero_rev = 0.0                 # output position [rev] with the stick centred
    kp_nm_per_rev = 0.8            # servo.pid_position.kp: the ceiling of K
    kd_nm_s_per_rev = 0.5          # servo.pid_position.kd: the ceiling of b (>= kp b / K)
    max_torque_nm = 4.0            # what the controller may apply (servo.max_current_A x kt)
    watchdog_timeout_s = 0.1       # sent in every command (0x027); at most loader.watchdog_timeout_s
    timeout_mode = 12              # servo.timeout_mode: 0 stopped, 12 zero velocity
    timeout_max_torque_nm = 5.0    # servo.timeout_max_torque_Nm (the timeout damping's limit)

The bus must be CAN FD (``[bus] fd = true``); every law the profile renders (the feel
law, the safe law) must be within the configured gains (``kp_scale``, ``kd_scale`` at
most 1). Every refusal is one :class:`~loader_rt.errors.ConfigError` line naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from loader_rt.config import (
    AxisConfig,
    Profile,
    axis_tables,
    check_keys,
    in_range,
    integer,
    number,
    state_period_s,
)
from loader_rt.drive_scale import DriveScale
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode
from loader_rt.moteus.law import Gains, scales
from loader_rt.moteus.protocol import IDS, PREFIXES, Mode
from loader_rt.odrive.config import feel_law

TIMEOUT_MODES = (Mode.STOPPED, Mode.ZERO_VELOCITY)
"""``servo.timeout_mode`` choices the link accepts: 0 (no torque) and 12 (damping by
``kd``), the ones the emulated controller renders and the tests hold; 10 (decelerate and
hold) and 15 (brake, a winding short of unknown damping) are not."""


@dataclass(frozen=True, slots=True)
class MoteusAxis:
    """One axis's controller (see the module docstring for the keys)."""

    axis: Axis
    id: int
    can_prefix: int
    scale: DriveScale
    gains: Gains
    max_torque_nm: float
    watchdog_timeout_s: float
    timeout_mode: Mode
    timeout_max_torque_nm: float


@dataclass(frozen=True, slots=True)
class MoteusConfig:
    """The moteus section of a profile, every axis's controller."""

    axes: Mapping[Axis, MoteusAxis]
    source_id: int
    compact: bool = False
    """The compact register layout (:func:`loader_rt.moteus.protocol.position_frame`)."""


_AXIS_KEYS = {"id", "can_prefix", "metres_per_turn", "direction", "zero_rev", "kp_nm_per_rev",
              "kd_nm_s_per_rev", "max_torque_nm", "watchdog_timeout_s", "timeout_mode",
              "timeout_max_torque_nm"}
_REQUIRED = ("id", "metres_per_turn", "kp_nm_per_rev", "kd_nm_s_per_rev", "max_torque_nm",
             "watchdog_timeout_s")


def moteus_config(profile: Profile) -> MoteusConfig:
    """The validated moteus section of ``profile`` (``ConfigError``, one line, if bad)."""
    if profile.loader.protocol != "moteus":
        raise ConfigError(f"profile {profile.name!r} does not use the moteus protocol "
                          "([loader] protocol = \"moteus\")")
    if not profile.bus.fd:
        raise ConfigError("[bus] fd = true is required with protocol \"moteus\" (its commands "
                          "are CAN FD frames of up to 64 bytes)")
    data = dict(profile.moteus)
    check_keys("moteus", data, {"source_id", "resolution", "axes"})
    source = integer("moteus.source_id", data.get("source_id", 0), 0, 127)
    resolution = data.get("resolution", "float")
    if resolution not in ("float", "compact"):
        raise ConfigError(f"moteus.resolution must be \"float\" or \"compact\", got {resolution!r}")
    tables = data.get("axes")
    if not isinstance(tables, dict) or not tables:
        raise ConfigError("[moteus.axes.<pitch|roll|yaw>] tables are required with protocol "
                          "\"moteus\" (id, metres_per_turn, kp_nm_per_rev ... per axis)")
    state_s = state_period_s(profile)
    if abs(state_s - profile.period_s) > 1e-9:
        raise ConfigError(f"loader.state_period_s must be the frame period {profile.period_s:g} s "
                          f"with protocol \"moteus\" (got {state_s:g} s): the state is the reply "
                          "to each frame's command")
    axes: dict[Axis, MoteusAxis] = {}
    ids: dict[tuple[int, int], str] = {}
    for axis, where, values in axis_tables("moteus.axes", tables, _AXIS_KEYS):
        try:
            ax_cfg = profile.axis(axis)
        except ConfigError:
            raise ConfigError(f"{where}: the profile has no axis {axis.label!r} "
                              f"([axes.{axis.label}])") from None
        mo = _axis(profile, ax_cfg, where, values)
        key = (mo.can_prefix, mo.id)
        if key in ids:
            raise ConfigError(f"{where}.id {mo.id} is already {ids[key]}'s: every controller "
                              "needs its own id")
        if mo.id == source:
            raise ConfigError(f"{where}.id {mo.id} is moteus.source_id, the host's own")
        ids[key] = where
        axes[axis] = mo
    for a in profile.axes:
        if a.axis not in axes:
            raise ConfigError(f"[moteus.axes.{a.axis.label}] is required: axis "
                              f"{a.axis.label!r} has no controller")
    return MoteusConfig(axes, source, resolution == "compact")


def _axis(profile: Profile, a: AxisConfig, where: str, v: dict[str, Any]) -> MoteusAxis:
    for key in _REQUIRED:
        if key not in v:
            raise ConfigError(f"{where}.{key} is required")
    dev = integer(f"{where}.id", v["id"], IDS.start, IDS.stop - 2)
    prefix = integer(f"{where}.can_prefix", v.get("can_prefix", 0), 0, PREFIXES.stop - 1)
    s = in_range(f"{where}.metres_per_turn", v["metres_per_turn"], 0.0, 1.0)
    direction = v.get("direction", 1)
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ConfigError(f"{where}.direction must be 1 or -1, got {direction!r}")
    zero = number(f"{where}.zero_rev", v.get("zero_rev", 0.0))
    if not math.isfinite(zero) or abs(zero) > 1e6:
        raise ConfigError(f"{where}.zero_rev must be finite, within +/- 1e6 rev")
    kp = in_range(f"{where}.kp_nm_per_rev", v["kp_nm_per_rev"], 0.0, 1e6)
    kd = in_range(f"{where}.kd_nm_s_per_rev", v["kd_nm_s_per_rev"], 0.0, 1e6)
    torque = in_range(f"{where}.max_torque_nm", v["max_torque_nm"], 0.0, 1e3)
    wd = in_range(f"{where}.watchdog_timeout_s", v["watchdog_timeout_s"], 0.0, 10.0)
    mode_value = v.get("timeout_mode", int(Mode.ZERO_VELOCITY))
    if isinstance(mode_value, bool) or mode_value not in [int(m) for m in TIMEOUT_MODES]:
        raise ConfigError(f"{where}.timeout_mode must be one of "
                          f"{', '.join(f'{int(m)} ({m.name.lower()})' for m in TIMEOUT_MODES)}, "
                          f"got {mode_value!r}")
    timeout_torque = in_range(f"{where}.timeout_max_torque_nm", v.get("timeout_max_torque_nm", 5.0),
                         0.0, 1e3)
    mo = MoteusAxis(a.axis, dev, prefix, DriveScale(s, direction, zero), Gains(kp, kd), torque,
                    wd, Mode(mode_value), timeout_torque)
    _check_watchdog(profile, where, wd)
    _check_render(profile, a, mo, where)
    return mo


def _check_watchdog(profile: Profile, where: str, wd_s: float) -> None:
    t, bound = profile.period_s, profile.loader.watchdog_timeout_s
    if wd_s > bound + 1e-12:
        raise ConfigError(f"{where}.watchdog_timeout_s {wd_s:g} s is longer than the profile's "
                          f"bound loader.watchdog_timeout_s {bound:g} s")
    if wd_s < 2 * t - 1e-12:
        raise ConfigError(f"{where}.watchdog_timeout_s {wd_s:g} s must be at least two frames "
                          f"({2 * t:g} s): every frame's command feeds it")


def _check_render(profile: Profile, a: AxisConfig, mo: MoteusAxis, where: str) -> None:
    """The torque range and the ceilings: every law the profile renders."""
    s = mo.scale.metres_per_turn
    torque = a.force_limit_n * s / (2 * math.pi)
    if torque > mo.max_torque_nm + 1e-12:
        raise ConfigError(
            f"{where}: axes.{a.axis.label}.force_limit_n {a.force_limit_n:g} N is {torque:.3g} Nm "
            f"at {s:g} m/turn, beyond max_torque_nm {mo.max_torque_nm:g}: lower metres_per_turn "
            "or force_limit_n")
    laws = [("the safe law", profile.loader.safe_gradient_n_per_m,
             profile.loader.safe_damping_n_s_per_m)]
    if profile.mode is CommandMode.GRADIENT and not profile.compensated:
        laws.append(("the feel law", *feel_law(a, profile.period_s)))
    for what, k, b in laws:
        try:
            sc = scales(mo.scale, mo.gains, k, b)
        except ValueError as err:
            raise ConfigError(f"{where}: {what}: {err} (raise servo.pid_position with moteus_tool "
                              "and the ceiling here, or a smaller metres_per_turn)") from None
        if k > 0 and sc.kd_scale > sc.kp_scale * (1 + 1e-9):
            # the reference: kd_scale "is internally limited to be no more than the kp scale"
            raise ConfigError(
                f"{where}: {what}: kd_scale {sc.kd_scale:.3g} above kp_scale {sc.kp_scale:.3g}, "
                "which moteus documents as its limit (the damping would be cut): "
                f"kd_nm_s_per_rev must be at least kp x b / K = "
                f"{mo.gains.kp_nm_per_rev * b / k:.3g} (servo.pid_position.kd too)")


__all__ = ["TIMEOUT_MODES", "MoteusAxis", "MoteusConfig", "moteus_config"]
