"""The CiA 402 objects the link and the emulated drive use, the drive state machine
(CiA 402-2, section 8.1.3: statusword decoding, controlword commands) and the CANopen
communication objects of CiA 301 (COB-IDs, NMT states, EMCY codes), written as data.

Pure: numbers and names, no CANopen stack (that is the ``canopen`` package, in
:mod:`loader_rt.canopen_net`).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from typing import NamedTuple

NODE_IDS = range(1, 128)
"""Valid CANopen node ids (CiA 301: 1..127)."""

# --------------------------------------------------------------------- CiA 301
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE, SDO_RX_BASE = 0x580, 0x600
HEARTBEAT_BASE = 0x700

SYNCHRONOUS = 1
"""PDO transmission type 1: a TPDO sampled and sent on every SYNC; an RPDO applied on
the next SYNC (CiA 301, 7.2.2.2)."""


class Nmt(enum.IntEnum):
    """NMT states as a heartbeat carries them (CiA 301, 7.2.8.3.2.1)."""

    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class Obj(enum.IntEnum):
    """Object indices (CiA 301 communication area, CiA 402 device profile area)."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    COB_ID_SYNC = 0x1005
    COB_ID_EMCY = 0x1014
    CONSUMER_HEARTBEAT_TIME = 0x1016
    PRODUCER_HEARTBEAT_TIME = 0x1017
    IDENTITY = 0x1018
    RPDO1_COMM = 0x1400
    RPDO1_MAP = 0x1600
    TPDO1_COMM = 0x1800
    TPDO1_MAP = 0x1A00
    ABORT_CONNECTION_OPTION = 0x6007
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION = 0x605A
    MODES_OF_OPERATION = 0x6060
    MODES_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_TORQUE = 0x6071
    MAX_TORQUE = 0x6072
    MOTOR_RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    SUPPORTED_DRIVE_MODES = 0x6502


CYCLIC_SYNCHRONOUS_TORQUE = 10
"""0x6060 / 0x6061: cyclic synchronous torque mode (CST)."""
CST_SUPPORTED_BIT = 0x200
"""0x6502 bit 9: CST supported."""


class AbortConnection(enum.IntEnum):
    """0x6007, the drive's reaction to a lost connection (a host heartbeat missing for
    its 0x1016 consumer time; CiA 402-2, 6.2.1)."""

    NO_ACTION = 0
    FAULT = 1
    DISABLE_VOLTAGE = 2
    QUICK_STOP = 3


class MapEntry(NamedTuple):
    """One PDO mapping entry (``index << 16 | subindex << 8 | bits``)."""

    object_index: int
    subindex: int
    bits: int

    @property
    def raw(self) -> int:
        return self.object_index << 16 | self.subindex << 8 | self.bits

    @classmethod
    def parse(cls, raw: int) -> MapEntry:
        return cls(raw >> 16 & 0xFFFF, raw >> 8 & 0xFF, raw & 0xFF)


RPDO1 = (MapEntry(Obj.CONTROLWORD, 0, 16), MapEntry(Obj.TARGET_TORQUE, 0, 16))
"""The command the host sends before every SYNC (4 bytes)."""
TPDO1 = (MapEntry(Obj.STATUSWORD, 0, 16), MapEntry(Obj.POSITION_ACTUAL, 0, 32))
"""The drive's word and position, sampled on every SYNC (6 bytes)."""
TPDO2 = (MapEntry(Obj.VELOCITY_ACTUAL, 0, 32), MapEntry(Obj.TORQUE_ACTUAL, 0, 16))
"""Velocity and torque actual, sampled on the same SYNC (6 bytes)."""

OBJECT_NAMES: Mapping[int, str] = {
    Obj.DEVICE_TYPE: "device type", Obj.SUPPORTED_DRIVE_MODES: "supported drive modes",
    Obj.MODES_DISPLAY: "modes of operation display", Obj.ERROR_CODE: "error code",
    Obj.CONTROLWORD: "controlword", Obj.STATUSWORD: "statusword",
    Obj.POSITION_ACTUAL: "position actual value", Obj.VELOCITY_ACTUAL: "velocity actual value",
    Obj.TARGET_TORQUE: "target torque", Obj.TORQUE_ACTUAL: "torque actual value",
    Obj.MODES_OF_OPERATION: "modes of operation", Obj.MAX_TORQUE: "max torque",
    Obj.MOTOR_RATED_TORQUE: "motor rated torque",
    Obj.CONSUMER_HEARTBEAT_TIME: "consumer heartbeat time",
    Obj.PRODUCER_HEARTBEAT_TIME: "producer heartbeat time",
    Obj.ABORT_CONNECTION_OPTION: "abort connection option code",
}


def object_name(index: int) -> str:
    """``0x6077 torque actual value`` (the index alone if unnamed)."""
    name = OBJECT_NAMES.get(index)
    return f"0x{index:04X}" + (f" {name}" if name else "")


# --------------------------------------------------------------------- CiA 402 state machine
class State(enum.Enum):
    """The drive states, each with its statusword mask and value (CiA 402-2, table 30)."""

    NOT_READY_TO_SWITCH_ON = (0x4F, 0x00)
    SWITCH_ON_DISABLED = (0x4F, 0x40)
    READY_TO_SWITCH_ON = (0x6F, 0x21)
    SWITCHED_ON = (0x6F, 0x23)
    OPERATION_ENABLED = (0x6F, 0x27)
    QUICK_STOP_ACTIVE = (0x6F, 0x07)
    FAULT_REACTION_ACTIVE = (0x4F, 0x0F)
    FAULT = (0x4F, 0x08)

    @property
    def label(self) -> str:
        return self.name.replace("_", " ")


SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400


def state_of(statusword: int) -> State | None:
    """The state a statusword says (None: a combination table 30 does not define)."""
    for st in State:
        mask, value = st.value
        if statusword & mask == value:
            return st
    return None


def statusword_text(statusword: int) -> str:
    """``statusword 0x0237 (OPERATION ENABLED)``: for every refusal and note."""
    st = state_of(statusword)
    return f"statusword 0x{statusword:04X} ({st.label if st else 'undefined'})"


def statusword(state: State, *, remote: bool = True, warning: bool = False) -> int:
    """The statusword a drive in ``state`` reports: table 30's value, voltage enabled
    (bit 4) while the power stage is on, remote (bit 9) and warning (bit 7) as given."""
    powered = state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                        State.QUICK_STOP_ACTIVE)
    return (state.value[1] | (SW_VOLTAGE_ENABLED if powered else 0)
            | (SW_REMOTE if remote else 0) | (SW_WARNING if warning else 0))


class Command(enum.IntEnum):
    """Controlword device-control commands (CiA 402-2, table 28; bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


def command_of(controlword: int) -> Command | None:
    """The command a controlword carries (fault reset wins; table 28's don't-cares)."""
    cw = controlword
    if cw & 0x80:
        return Command.FAULT_RESET
    if not cw & 0x02:
        return Command.DISABLE_VOLTAGE
    if not cw & 0x04:
        return Command.QUICK_STOP
    if cw & 0x0F == 0x06 or cw & 0x0F == 0x0E:
        return Command.SHUTDOWN
    if cw & 0x0F == 0x07:
        return Command.SWITCH_ON
    if cw & 0x0F == 0x0F:
        return Command.ENABLE_OPERATION
    return None


def transition(state: State, command: Command | None) -> State:
    """The state after ``command`` in ``state`` (CiA 402-2, figure 11, transitions 2-12
    and 15-16; an undefined command leaves the state as it is). A fault reset is a
    rising edge of bit 7: the caller passes it only on the edge. ENABLE OPERATION in
    READY TO SWITCH ON is transition 3 alone here (table 28 allows 3 + 4 at once; the
    link never asks for it: it walks one transition a SYNC)."""
    if command is None:
        return state
    if state is State.FAULT:
        return State.SWITCH_ON_DISABLED if command is Command.FAULT_RESET else state
    if state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
        return state
    if command is Command.DISABLE_VOLTAGE:
        return State.SWITCH_ON_DISABLED
    if command is Command.QUICK_STOP:
        return State.QUICK_STOP_ACTIVE if state is State.OPERATION_ENABLED \
            else State.SWITCH_ON_DISABLED if state is not State.QUICK_STOP_ACTIVE else state
    if state is State.QUICK_STOP_ACTIVE:
        return State.OPERATION_ENABLED if command is Command.ENABLE_OPERATION else state
    return _ENABLE_PATH.get((state, command), state)


_ENABLE_PATH: Mapping[tuple[State, Command], State] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,       # 2
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): State.SWITCHED_ON,             # 3
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): State.SWITCHED_ON,      # 3
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,       # 4
    (State.OPERATION_ENABLED, Command.SWITCH_ON): State.SWITCHED_ON,              # 5
    (State.SWITCHED_ON, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,              # 6
    (State.OPERATION_ENABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,        # 8
}

ENABLE_WALK: Mapping[State, Command] = {
    State.SWITCH_ON_DISABLED: Command.SHUTDOWN,
    State.READY_TO_SWITCH_ON: Command.SWITCH_ON,
    State.SWITCHED_ON: Command.ENABLE_OPERATION,
    State.OPERATION_ENABLED: Command.ENABLE_OPERATION,
    State.QUICK_STOP_ACTIVE: Command.DISABLE_VOLTAGE,
}
"""The command the host sends in each state on its way to OPERATION ENABLED (one
transition per SYNC: SWITCH ON DISABLED -> READY TO SWITCH ON -> SWITCHED ON ->
OPERATION ENABLED). FAULT is absent: only a re-arm sends a fault reset."""

# --------------------------------------------------------------------- EMCY (CiA 301 table 21, CiA 402)
EMCY_NAMES: Mapping[int, str] = {
    0x0000: "error reset",
    0x1000: "generic error",
    0x2000: "current",
    0x3000: "voltage",
    0x4000: "temperature",
    0x5000: "device hardware",
    0x6000: "device software",
    0x7000: "additional modules",
    0x8000: "monitoring",
    0x9000: "external error",
    0xF000: "additional functions",
    0x2310: "continuous over-current",
    0x2320: "short circuit",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature (device)",
    0x4310: "excess temperature (drive)",
    0x5530: "EEPROM/data storage error",
    0x7305: "incremental encoder 1 broken",
    0x8130: "life guard error or heartbeat error",
    0x8400: "velocity speed controller",
    0x8611: "following error",
    0xFF00: "device specific",
}


def emcy_text(code: int) -> str:
    """``EMCY 0x2310 (continuous over-current)``: the class name where the code is
    not listed (the high byte's class, CiA 301 table 21)."""
    name = EMCY_NAMES.get(code) or EMCY_NAMES.get(code & 0xFF00) or \
        EMCY_NAMES.get(code & 0xF000, "unknown")
    return f"EMCY 0x{code:04X} ({name})"


__all__ = ["CST_SUPPORTED_BIT", "CYCLIC_SYNCHRONOUS_TORQUE", "EMCY_NAMES", "ENABLE_WALK",
           "HEARTBEAT_BASE", "NODE_IDS", "RPDO1", "SYNCHRONOUS", "SYNC_COB_ID", "TPDO1",
           "TPDO2", "AbortConnection", "Command", "MapEntry", "Nmt", "Obj", "State",
           "command_of", "emcy_text", "object_name", "state_of", "statusword",
           "statusword_text", "transition"]
