"""ODrive CANSimple on classic CAN: ids, enums and every message the link and the
emulated drive exchange, for firmware 0.6 (default) and 0.5.

The wire encoding is written as data (:data:`LAYOUTS`), next to its spec: ODrive's
CANSimple documentation and its DBC files ``odrive-cansimple-0.6.10.dbc`` and
``odrive-cansimple-0.5.6.dbc`` (``tests/test_odrive_protocol.py`` holds every layout
here against those files with cantools). Ids are 11 bit, ``node_id << 5 | cmd_id``;
signals are little endian (Intel), floats IEEE-754 single precision.

The two firmwares differ where the link cares:

* the **Heartbeat**: 0.6 carries ``Axis_Error`` (the active errors), ``Axis_State``,
  ``Procedure_Result`` and the trajectory-done bit; 0.5 carries ``Axis_Error``,
  ``Axis_State`` and one flag per sub-object (motor, encoder, controller error) and
  the trajectory-done bit in bit 63;
* the error bits (:data:`AXIS_ERRORS`): 0.6's ``ODriveError`` (watchdog expired is
  bit 24), 0.5's ``AxisError`` (watchdog expired is bit 11);
* 0.6 answers ``Get_Version`` (cmd 0x00), has ``Get_Error`` (active errors and the
  disarm reason), ``Get_Torques`` and the SDO pair ``RxSdo``/``TxSdo``; 0.5 has none
  of them, and its ``Clear_Errors`` has no data byte.

Pure: struct-level packing, no python-can, no cantools. Messages are named tuples
(:class:`SetInputPos`, :class:`Heartbeat` ...): :func:`encode` packs one for a node,
:func:`decode` unpacks a frame's data by its command id.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

NODE_IDS = range(64)
"""Valid node ids (six bits of the 11-bit id)."""

MAX_DLC = 8


class Firmware(enum.Enum):
    """The CANSimple message layouts (the firmware family)."""

    V0_5 = "0.5"
    V0_6 = "0.6"

    @classmethod
    def parse(cls, text: str) -> Firmware:
        """The firmware of ``"0.5"``/``"0.6"``; ``ValueError`` naming the choices."""
        for fw in cls:
            if fw.value == text:
                return fw
        raise ValueError(f"unknown ODrive firmware {text!r} (choose from "
                         + ", ".join(repr(f.value) for f in cls) + ")")


class Cmd(enum.IntEnum):
    """CANSimple command ids (the low 5 bits of the arbitration id)."""

    GET_VERSION = 0x00  # 0.6 only
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03  # 0.6 (0.5: Get_Motor_Error)
    RX_SDO = 0x04  # 0.6 (0.5: Get_Encoder_Error)
    TX_SDO = 0x05  # 0.6 (0.5: Get_Sensorless_Error)
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    CLEAR_ERRORS = 0x18
    SET_POS_GAIN = 0x1A
    SET_VEL_GAINS = 0x1B
    GET_TORQUES = 0x1C  # 0.6 (0.5: Get_ADC_Voltage)


class AxisState(enum.IntEnum):
    """``AxisState`` (both firmwares)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class SdoOpcode(enum.IntEnum):
    READ = 0
    WRITE = 1


AXIS_ERRORS: Mapping[Firmware, Mapping[int, str]] = {
    Firmware.V0_6: {
        0x1: "INITIALIZING", 0x2: "SYSTEM_LEVEL", 0x4: "TIMING_ERROR",
        0x8: "MISSING_ESTIMATE", 0x10: "BAD_CONFIG", 0x20: "DRV_FAULT",
        0x40: "MISSING_INPUT", 0x100: "DC_BUS_OVER_VOLTAGE", 0x200: "DC_BUS_UNDER_VOLTAGE",
        0x400: "DC_BUS_OVER_CURRENT", 0x800: "DC_BUS_OVER_REGEN_CURRENT",
        0x1000: "CURRENT_LIMIT_VIOLATION", 0x2000: "MOTOR_OVER_TEMP",
        0x4000: "INVERTER_OVER_TEMP", 0x8000: "VELOCITY_LIMIT_VIOLATION",
        0x10000: "POSITION_LIMIT_VIOLATION", 0x1000000: "WATCHDOG_TIMER_EXPIRED",
        0x2000000: "ESTOP_REQUESTED", 0x4000000: "SPINOUT_DETECTED",
        0x8000000: "BRAKE_RESISTOR_DISARMED", 0x10000000: "THERMISTOR_DISCONNECTED",
        0x40000000: "CALIBRATION_ERROR",
    },
    Firmware.V0_5: {
        0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x80: "SENSORLESS_ESTIMATOR_FAILED",
        0x100: "ENCODER_FAILED", 0x200: "CONTROLLER_FAILED", 0x800: "WATCHDOG_TIMER_EXPIRED",
        0x1000: "MIN_ENDSTOP_PRESSED", 0x2000: "MAX_ENDSTOP_PRESSED",
        0x4000: "ESTOP_REQUESTED", 0x20000: "HOMING_WITHOUT_ENDSTOP", 0x40000: "OVER_TEMP",
        0x80000: "UNKNOWN_POSITION",
    },
}
"""Axis error bits by name (0.6: ``ODriveError``; 0.5: ``AxisError``), as in the DBCs."""

WATCHDOG_EXPIRED: Mapping[Firmware, int] = {Firmware.V0_6: 0x1000000, Firmware.V0_5: 0x800}
"""The watchdog-expired bit of each firmware's axis error."""


def error_names(firmware: Firmware, bits: int) -> str:
    """``"WATCHDOG_TIMER_EXPIRED|DRV_FAULT"`` for ``bits`` (unknown bits in hex)."""
    names = AXIS_ERRORS[firmware]
    out = [name for bit, name in names.items() if bits & bit]
    rest = bits & ~sum(names)
    if rest:
        out.append(f"0x{rest:x}")
    return "|".join(out) if out else "NONE"


def arbitration_id(node_id: int, cmd: int) -> int:
    """``node_id << 5 | cmd`` (``ValueError`` outside 0..63 / 0..31)."""
    if node_id not in NODE_IDS or not 0 <= cmd < 32:
        raise ValueError(f"node id must be 0..63 and cmd 0..31, got {node_id!r}, {cmd!r}")
    return node_id << 5 | cmd


def split_id(arb_id: int) -> tuple[int, int]:
    """``(node_id, cmd)`` of an 11-bit CANSimple id."""
    return arb_id >> 5 & 0x3F, arb_id & 0x1F


# --------------------------------------------------------------------------- messages
# host -> drive
class SetAxisState(NamedTuple):
    requested_state: int


class SetControllerMode(NamedTuple):
    control_mode: int
    input_mode: int


class SetInputPos(NamedTuple):
    input_pos_turns: float
    vel_ff_turns_per_s: float
    torque_ff_nm: float


class SetInputTorque(NamedTuple):
    input_torque_nm: float


class SetLimits(NamedTuple):
    velocity_limit_turns_per_s: float
    current_limit_a: float


class SetPosGain(NamedTuple):
    pos_gain_per_s: float
    """``(turn/s) / turn``."""


class SetVelGains(NamedTuple):
    vel_gain_nm_s_per_turn: float
    vel_integrator_gain: float


class ClearErrors(NamedTuple):
    identify: int = 0


class RxSdo(NamedTuple):
    opcode: int
    endpoint_id: int
    value: int
    """The raw 32-bit value (a write's data; 0 for a read)."""


# drive -> host
class Heartbeat(NamedTuple):
    axis_error: int
    axis_state: int
    procedure_result: int = 0
    """0.6 only (0 on 0.5)."""
    trajectory_done: int = 0
    motor_error_flag: int = 0
    """0.5 only (0 on 0.6)."""
    encoder_error_flag: int = 0
    controller_error_flag: int = 0


class EncoderEstimates(NamedTuple):
    pos_turns: float
    vel_turns_per_s: float


class Torques(NamedTuple):
    torque_target_nm: float
    torque_estimate_nm: float


class Version(NamedTuple):
    protocol_version: int
    hw_major: int
    hw_minor: int
    hw_variant: int
    fw_major: int
    fw_minor: int
    fw_revision: int
    fw_unreleased: int


class GetError(NamedTuple):
    active_errors: int
    disarm_reason: int


class TxSdo(NamedTuple):
    endpoint_id: int
    value: int
    """The raw 32-bit value (reinterpret with :func:`sdo_float` / as an integer)."""


# --------------------------------------------------------------------------- layouts
@dataclass(frozen=True, slots=True)
class Field:
    """One signal: its start bit and width (Intel order) and how its raw bits read."""

    start: int
    bits: int
    kind: str = "u"
    """``u`` unsigned, ``s`` signed, ``f`` float32."""
    scale: float = 1.0

    def raw(self, value: float) -> int:
        if self.kind == "f":
            return int.from_bytes(struct.pack("<f", value), "little")
        q = round(value / self.scale) if self.scale != 1.0 else int(value)
        if self.kind == "s":
            lo, hi = -(1 << (self.bits - 1)), (1 << (self.bits - 1)) - 1
            q = lo if q < lo else hi if q > hi else q  # saturate: never wrap round
            return q & ((1 << self.bits) - 1)
        hi = (1 << self.bits) - 1
        return 0 if q < 0 else hi if q > hi else q

    def value(self, raw: int) -> float | int:
        if self.kind == "f":
            return float(struct.unpack("<f", raw.to_bytes(4, "little"))[0])
        if self.kind == "s" and raw >> (self.bits - 1):
            raw -= 1 << self.bits
        return raw * self.scale if self.scale != 1.0 else raw


@dataclass(frozen=True, slots=True)
class Layout:
    """One message of one firmware: its DBC name (without ``AxisN_``), command id,
    length, sender and the fields of its named tuple, in order."""

    name: str
    cmd: Cmd
    length: int
    from_drive: bool
    type: type[Any]
    fields: tuple[Field, ...]


def _f32(start: int) -> Field:
    return Field(start, 32, "f")


_MILLI = 0.001
"""``Vel_FF`` and ``Torque_FF`` of Set_Input_Pos: int16, 0.001 turn/s and 0.001 Nm."""

TORQUE_FF_LSB_NM = _MILLI
TORQUE_FF_MAX_NM = 32767 * _MILLI
"""The largest ``Torque_FF`` Set_Input_Pos can carry (int16 x 1 mNm)."""

_COMMON = (
    Layout("Set_Axis_State", Cmd.SET_AXIS_STATE, 8, False, SetAxisState, (Field(0, 32),)),
    Layout("Get_Encoder_Estimates", Cmd.GET_ENCODER_ESTIMATES, 8, True, EncoderEstimates,
           (_f32(0), _f32(32))),
    Layout("Set_Controller_Mode", Cmd.SET_CONTROLLER_MODE, 8, False, SetControllerMode,
           (Field(0, 32), Field(32, 32))),
    Layout("Set_Input_Pos", Cmd.SET_INPUT_POS, 8, False, SetInputPos,
           (_f32(0), Field(32, 16, "s", _MILLI), Field(48, 16, "s", _MILLI))),
    Layout("Set_Input_Torque", Cmd.SET_INPUT_TORQUE, 8, False, SetInputTorque, (_f32(0),)),
    Layout("Set_Limits", Cmd.SET_LIMITS, 8, False, SetLimits, (_f32(0), _f32(32))),
    Layout("Set_Pos_Gain", Cmd.SET_POS_GAIN, 8, False, SetPosGain, (_f32(0),)),
    Layout("Set_Vel_Gains", Cmd.SET_VEL_GAINS, 8, False, SetVelGains, (_f32(0), _f32(32))),
)

LAYOUTS: Mapping[Firmware, Mapping[Cmd, Layout]] = {
    Firmware.V0_6: {lay.cmd: lay for lay in (*_COMMON,
        Layout("Get_Version", Cmd.GET_VERSION, 8, True, Version,
               tuple(Field(8 * i, 8) for i in range(8))),
        Layout("Heartbeat", Cmd.HEARTBEAT, 8, True, Heartbeat,
               (Field(0, 32), Field(32, 8), Field(40, 8), Field(48, 1), Field(0, 0),
                Field(0, 0), Field(0, 0))),
        Layout("Get_Error", Cmd.GET_ERROR, 8, True, GetError, (Field(0, 32), Field(32, 32))),
        Layout("RxSdo", Cmd.RX_SDO, 8, False, RxSdo, (Field(0, 8), Field(8, 16), Field(32, 32))),
        Layout("TxSdo", Cmd.TX_SDO, 8, True, TxSdo, (Field(8, 16), Field(32, 32))),
        Layout("Clear_Errors", Cmd.CLEAR_ERRORS, 1, False, ClearErrors, (Field(0, 8),)),
        Layout("Get_Torques", Cmd.GET_TORQUES, 8, True, Torques, (_f32(0), _f32(32))),
    )},
    Firmware.V0_5: {lay.cmd: lay for lay in (*_COMMON,
        # Heartbeat fields in the named tuple's order; procedure_result is absent (0)
        Layout("Heartbeat", Cmd.HEARTBEAT, 8, True, Heartbeat,
               (Field(0, 32), Field(32, 8), Field(0, 0), Field(63, 1), Field(40, 1),
                Field(48, 1), Field(56, 1))),
        Layout("Clear_Errors", Cmd.CLEAR_ERRORS, 0, False, ClearErrors, (Field(0, 0),)),
    )},
}
"""Every message the link and the emulated drive use, per firmware. A field of width 0
is absent from that firmware's frame (it decodes as 0)."""

_BY_TYPE: Mapping[Firmware, Mapping[type[Any], Layout]] = {
    fw: {lay.type: lay for lay in table.values()} for fw, table in LAYOUTS.items()}


def layout(firmware: Firmware, cmd: int) -> Layout | None:
    """The layout of ``cmd`` on ``firmware`` (None: that firmware has no such message)."""
    try:
        return LAYOUTS[firmware].get(Cmd(cmd))
    except ValueError:
        return None  # not a CANSimple command we know


def has(firmware: Firmware, message_type: type[Any]) -> bool:
    """Whether ``firmware`` knows ``message_type`` (0.5 has no Get_Version, SDO ...)."""
    return message_type in _BY_TYPE[firmware]


def encode(firmware: Firmware, node_id: int, msg: NamedTuple) -> tuple[int, bytes]:
    """``(arbitration_id, data)`` of ``msg`` for ``node_id``; scaled integers saturate
    at their range (Torque_FF beyond +/- 32.767 Nm is sent as the limit, never wrapped).

    ``ValueError`` if ``firmware`` has no such message (0.5 and Get_Torques ...).
    """
    lay = _BY_TYPE[firmware].get(type(msg))
    if lay is None:
        raise ValueError(f"ODrive firmware {firmware.value} has no {type(msg).__name__}")
    word = 0
    for f, v in zip(lay.fields, msg, strict=True):
        if f.bits:
            word |= f.raw(v) << f.start
    return arbitration_id(node_id, lay.cmd), word.to_bytes(MAX_DLC, "little")[:lay.length]


def decode(firmware: Firmware, cmd: int, data: bytes) -> Any:
    """The named tuple of a frame's ``data`` on ``cmd``; ``ValueError`` if ``firmware``
    has no such message or the frame is shorter than its layout."""
    lay = layout(firmware, cmd)
    if lay is None:
        raise ValueError(f"ODrive firmware {firmware.value} has no command 0x{cmd:02x}")
    if len(data) < lay.length:
        raise ValueError(f"{lay.name}: {len(data)} bytes, expected {lay.length}")
    word = int.from_bytes(bytes(data[:MAX_DLC]), "little")
    return lay.type(*(f.value(word >> f.start & ((1 << f.bits) - 1)) if f.bits else 0
                      for f in lay.fields))


def quantise(firmware: Firmware, msg: NamedTuple) -> Any:
    """``msg`` as the drive reads it (encoded, then decoded): the wire's resolution."""
    arb_id, data = encode(firmware, 0, msg)
    return decode(firmware, arb_id & 0x1F, data)


def sdo_float(raw: int) -> float:
    """A TxSdo/RxSdo 32-bit value read as float32 (``watchdog_timeout``)."""
    return float(struct.unpack("<f", (raw & 0xFFFFFFFF).to_bytes(4, "little"))[0])


def sdo_raw(value: float | bool | int) -> int:
    """The 32-bit SDO value of a float (float32) or an integer/bool endpoint."""
    if isinstance(value, bool | int):
        return int(value) & 0xFFFFFFFF
    if not math.isfinite(value):
        raise ValueError(f"SDO value must be finite, got {value!r}")
    return int.from_bytes(struct.pack("<f", value), "little")


__all__ = [
    "AXIS_ERRORS", "LAYOUTS", "NODE_IDS", "TORQUE_FF_LSB_NM", "TORQUE_FF_MAX_NM",
    "WATCHDOG_EXPIRED", "AxisState", "ClearErrors", "Cmd", "ControlMode", "EncoderEstimates",
    "Field", "Firmware", "GetError", "Heartbeat", "InputMode", "Layout", "RxSdo",
    "SdoOpcode", "SetAxisState", "SetControllerMode", "SetInputPos", "SetInputTorque",
    "SetLimits", "SetPosGain", "SetVelGains", "Torques", "TxSdo", "Version",
    "arbitration_id", "decode", "encode", "error_names", "has", "layout", "quantise",
    "sdo_float", "sdo_raw", "split_id",
]
