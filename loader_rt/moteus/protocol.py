"""The moteus register protocol over CAN FD, as far as a loader needs it.

Written from mjbots' reference (``docs/reference.md``, "A. register command set": the
arbitration id, the subframes, the registers 0x000..0x00f and 0x020..0x027, their
int8/int16/int32/float scalings); tests/test_moteus_protocol.py holds every frame
here against the upstream ``moteus`` library (``moteus.protocol.parse_registers``,
``moteus.protocol.Writer``, ``moteus.Controller.make_position``).

**Ids** are extended: ``can_prefix << 16 | 0x8000 (reply requested) | source << 8 |
destination``; a device answers on ``can_prefix << 16 | its id << 8 | the requester``.

**Frames** are a sequence of subframes: ``0x00 | type << 2 | n`` writes ``n`` (1..3,
else 0 and a count byte) consecutive registers from a start register (a varuint),
each value in the type's width (int8, int16, int32, float32); ``0x10 | ...`` reads
them (no values); ``0x20 | ...`` is the device's reply, laid out as a write;
``0x30``/``0x31`` a write/read error (register, code); ``0x50`` a no-op, the padding up
to the next CAN FD length. An integer register is a scaled value (``value / scale``,
saturating), its most negative value is NaN ("unset").

Pure: struct-level packing, no python-can. :func:`position_frame` and
:func:`stop_frame` build the link's command (mode, the position registers and the
query in one frame); :func:`parse` reads any frame; :func:`reply_frame` is the
emulated device's answer to a query.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

from loader_rt.fd import fd_length

IDS = range(1, 128)
"""Valid device ids (0 is the host's, 127 the broadcast)."""
PREFIXES = range(1 << 13)
"""Valid ``can.prefix`` values (the upper 13 bits of the 29-bit id)."""
REPLY_REQUESTED = 0x8000
PAD = 0x50
"""The no-op subframe: the padding of a frame up to its CAN FD length."""


class Res(enum.IntEnum):
    """A register value's width (the type bits of a subframe)."""

    INT8 = 0
    INT16 = 1
    INT32 = 2
    F32 = 3


_STRUCT = {Res.INT8: struct.Struct("<b"), Res.INT16: struct.Struct("<h"),
           Res.INT32: struct.Struct("<i"), Res.F32: struct.Struct("<f")}
_MAX = {Res.INT8: 127, Res.INT16: 32767, Res.INT32: 2147483647}


class Reg(enum.IntEnum):
    """The registers the link and the emulated device use (reference, A.2b)."""

    MODE = 0x000
    POSITION = 0x001
    VELOCITY = 0x002
    TORQUE = 0x003
    VOLTAGE = 0x00D
    TEMPERATURE = 0x00E
    FAULT = 0x00F
    COMMAND_POSITION = 0x020
    COMMAND_VELOCITY = 0x021
    COMMAND_FEEDFORWARD_TORQUE = 0x022
    COMMAND_KP_SCALE = 0x023
    COMMAND_KD_SCALE = 0x024
    COMMAND_MAXIMUM_TORQUE = 0x025
    COMMAND_STOP_POSITION = 0x026
    COMMAND_TIMEOUT = 0x027


class Mode(enum.IntEnum):
    """Register 0x000 (the values a loader meets)."""

    STOPPED = 0
    FAULT = 1
    POSITION = 10
    TIMEOUT = 11
    ZERO_VELOCITY = 12
    BRAKE = 15


FAULTS: Mapping[int, str] = {
    32: "calibration fault", 33: "motor driver fault", 34: "over voltage",
    35: "encoder fault", 36: "motor not configured", 37: "pwm cycle overrun",
    38: "over temperature", 39: "outside limit",
}
"""Register 0x00f's codes (reference, 0x00f "Fault code")."""


def fault_name(code: int) -> str:
    """``"33 motor driver fault"`` (an unknown code by its number)."""
    return f"{code} {FAULTS.get(code, 'fault')}"


_SCALE: Mapping[int, tuple[float, float, float]] = {
    **{int(r): (0.01, 0.0001, 0.00001) for r in (Reg.POSITION, Reg.COMMAND_POSITION,
                                                  Reg.COMMAND_STOP_POSITION)},
    **{int(r): (0.1, 0.00025, 0.00001) for r in (Reg.VELOCITY, Reg.COMMAND_VELOCITY)},
    **{int(r): (0.5, 0.01, 0.001) for r in (Reg.TORQUE, Reg.COMMAND_FEEDFORWARD_TORQUE,
                                            Reg.COMMAND_MAXIMUM_TORQUE)},
    **{int(r): (1 / 127, 1 / 32767, 1 / 2147483647) for r in (Reg.COMMAND_KP_SCALE,
                                                              Reg.COMMAND_KD_SCALE)},
    int(Reg.VOLTAGE): (0.5, 0.1, 0.001),
    int(Reg.TEMPERATURE): (1.0, 0.1, 0.001),
    int(Reg.COMMAND_TIMEOUT): (0.01, 0.001, 0.000001),
}
"""The int8/int16/int32 scale of each scaled register (a float is the value itself);
the rest (mode, fault) are plain integers."""


def to_raw(reg: int, res: Res, value: float) -> float | int:
    """The number a register subframe carries for ``value`` (saturating; NaN is the
    most negative integer)."""
    if res is Res.F32:
        return float(value)
    scale = _SCALE.get(reg)
    if scale is None:
        return int(value)
    if not math.isfinite(value):
        return -_MAX[res] - 1
    q = value / scale[res]
    hi = _MAX[res]
    return int(-hi if q < -hi else hi if q > hi else q)  # (truncation, as upstream)


def from_raw(reg: int, res: Res, raw: float | int) -> float | int:
    """The value of a register subframe's number (NaN for the most negative integer
    of a scaled register)."""
    if res is Res.F32:
        return float(raw)
    scale = _SCALE.get(reg)
    if scale is None:
        return int(raw)
    if raw == -_MAX[res] - 1:
        return math.nan
    return raw * scale[res]


def arbitration_id(source: int, dest: int, *, prefix: int = 0, reply: bool = True) -> int:
    """``prefix << 16 | 0x8000 (reply) | source << 8 | dest`` (``ValueError`` outside
    0..127 / the 13-bit prefix)."""
    if not (0 <= source < 128 and 0 <= dest < 128 and prefix in PREFIXES):
        raise ValueError(f"source and destination must be 0..127 and the prefix 13 bits, got "
                         f"{source!r}, {dest!r}, {prefix!r}")
    return prefix << 16 | (REPLY_REQUESTED if reply else 0) | source << 8 | dest


class Address(NamedTuple):
    prefix: int
    reply: bool
    source: int
    dest: int


def split_id(arb_id: int) -> Address:
    """The parts of a 29-bit moteus id."""
    return Address(arb_id >> 16 & 0x1FFF, bool(arb_id & REPLY_REQUESTED), arb_id >> 8 & 0x7F,
                   arb_id & 0x7F)


# --------------------------------------------------------------------------- writing
class _Out:
    def __init__(self) -> None:
        self.buf = bytearray()

    def varuint(self, value: int) -> None:
        while True:
            byte, value = value & 0x7F, value >> 7
            self.buf.append(byte | (0x80 if value else 0))
            if not value:
                return

    def block(self, base: int, start: int, res: Res, count: int) -> None:
        """A subframe header: ``count`` registers of ``res`` from ``start``."""
        head = base | res << 2
        if count <= 3:
            self.buf.append(head | count)
        else:
            self.buf += bytes((head, count))
        self.varuint(start)

    def values(self, reg: int, res: Res, values: Iterable[float]) -> None:
        for i, v in enumerate(values):
            self.buf += _STRUCT[res].pack(to_raw(reg + i, res, v))


def _runs(regs: Sequence[tuple[int, Res]]) -> list[tuple[int, Res, int]]:
    """``(start, res, count)`` of consecutive registers of one width."""
    out: list[tuple[int, Res, int]] = []
    for reg, res in sorted(regs):
        if out and out[-1][1] is res and out[-1][0] + out[-1][2] == reg:
            start, r, n = out[-1]
            out[-1] = (start, r, n + 1)
        else:
            out.append((reg, res, 1))
    return out


def write_registers(out: _Out, values: Sequence[tuple[int, Res, float]], *,
                    base: int = 0x00) -> None:
    """Write (``base`` 0x00) or reply (0x20) subframes of ``values``."""
    by_reg = {reg: (res, v) for reg, res, v in values}
    for start, res, n in _runs([(reg, res) for reg, (res, _) in by_reg.items()]):
        out.block(base, start, res, n)
        out.values(start, res, (by_reg[start + i][1] for i in range(n)))


QUERY: tuple[tuple[int, Res], ...] = (
    (Reg.MODE, Res.INT8), (Reg.POSITION, Res.F32), (Reg.VELOCITY, Res.F32),
    (Reg.TORQUE, Res.F32), (Reg.VOLTAGE, Res.INT8), (Reg.TEMPERATURE, Res.INT8),
    (Reg.FAULT, Res.INT8))
"""What the link asks in every frame (the upstream library's default query: mode,
position, velocity, torque, voltage, temperature, fault)."""


QUERY_COMPACT: tuple[tuple[int, Res], ...] = (
    (Reg.MODE, Res.INT32), (Reg.POSITION, Res.INT32), (Reg.VELOCITY, Res.INT32),
    (Reg.TORQUE, Res.INT32), (Reg.VOLTAGE, Res.INT8), (Reg.TEMPERATURE, Res.INT8),
    (Reg.FAULT, Res.INT8))
"""The same registers in the compact layout (one int32 block: 1e-5 rev, 1e-5 rev/s,
1 mNm; a byte shorter to ask)."""


def query_registers(out: _Out, regs: Sequence[tuple[int, Res]] = QUERY) -> None:
    for start, res, n in _runs(list(regs)):
        out.block(0x10, start, res, n)


def padded(data: bytes | bytearray) -> bytes:
    """``data`` padded with no-ops to the next CAN FD length (``ValueError`` above 64)."""
    return bytes(data) + bytes((PAD,)) * (fd_length(len(data)) - len(data))


class PositionCommand(NamedTuple):
    """Mode 10 with registers 0x020..0x025 and 0x027 (units: rev, rev/s, Nm, s)."""

    position_rev: float
    velocity_rev_per_s: float
    feedforward_torque_nm: float
    kp_scale: float
    kd_scale: float
    maximum_torque_nm: float
    watchdog_timeout_s: float


_COMMAND_REGS = (Reg.COMMAND_POSITION, Reg.COMMAND_VELOCITY, Reg.COMMAND_FEEDFORWARD_TORQUE,
                 Reg.COMMAND_KP_SCALE, Reg.COMMAND_KD_SCALE, Reg.COMMAND_MAXIMUM_TORQUE,
                 Reg.COMMAND_TIMEOUT)
_COMPACT = (Res.INT32, None, Res.INT32, Res.INT16, Res.INT16, Res.INT16, Res.INT16)
"""The compact layout's widths (None: not sent, its documented default 0): position
1e-5 rev, feedforward 1 mNm, the scales 1/32767, maximum torque 10 mNm, the watchdog
1 ms. With :data:`QUERY_COMPACT` the frame is 32 bytes instead of 48 (three axes at
1 kHz on one 1 / 5 Mbit/s bus: 72.5 % worst case, tests/test_moteus_closed_loop.py)."""


def position_frame(cmd: PositionCommand, *, query: bool = True, compact: bool = False) -> bytes:
    """The frame of ``cmd`` (mode 10 first, then the registers, then the query), padded:
    every register as float32 (exact to the float), or ``compact`` (``ValueError`` for a
    velocity other than 0, which that layout does not carry)."""
    out = _Out()
    write_registers(out, [(Reg.MODE, Res.INT8, int(Mode.POSITION))])
    if compact:
        if cmd.velocity_rev_per_s != 0.0:
            raise ValueError("the compact layout carries no velocity command (it is 0)")
        write_registers(out, [(int(r), res, v) for r, res, v in
                              zip(_COMMAND_REGS, _COMPACT, cmd, strict=True) if res is not None])
    else:
        write_registers(out, [(int(r), Res.F32, v) for r, v in zip(_COMMAND_REGS, cmd, strict=True)])
    if query:
        query_registers(out, QUERY_COMPACT if compact else QUERY)
    return padded(out.buf)


def stop_frame(*, query: bool = True, compact: bool = False) -> bytes:
    """Mode 0 (stopped: no torque; clears a latched timeout or fault), with the query."""
    out = _Out()
    write_registers(out, [(Reg.MODE, Res.INT8, int(Mode.STOPPED))])
    if query:
        query_registers(out, QUERY_COMPACT if compact else QUERY)
    return padded(out.buf)


def query_frame(*, compact: bool = False) -> bytes:
    """The query alone (nothing written), padded."""
    out = _Out()
    query_registers(out, QUERY_COMPACT if compact else QUERY)
    return padded(out.buf)


def reply_frame(values: Sequence[tuple[int, Res, float]]) -> bytes:
    """A device's reply subframes of ``values`` (register, width, value), padded."""
    out = _Out()
    write_registers(out, values, base=0x20)
    return padded(out.buf)


# --------------------------------------------------------------------------- parsing
class Parsed(NamedTuple):
    """A frame's subframes, values scaled (as ``moteus.protocol.parse_registers``)."""

    writes: dict[int, float | int]
    replies: dict[int, float | int]
    reads: list[tuple[int, Res]]
    errors: list[tuple[int, int]]


class _In:
    def __init__(self, data: bytes) -> None:
        self.data, self.at = data, 0

    def byte(self) -> int:
        if self.at >= len(self.data):
            raise ValueError("frame ends inside a subframe")
        b = self.data[self.at]
        self.at += 1
        return b

    def varuint(self) -> int:
        value = 0
        for i in range(5):
            b = self.byte()
            value |= (b & 0x7F) << (7 * i)
            if not b & 0x80:
                return value
        raise ValueError("varuint longer than 5 bytes")

    def value(self, res: Res) -> float | int:
        st = _STRUCT[res]
        if self.at + st.size > len(self.data):
            raise ValueError("frame ends inside a register value")
        (v,) = st.unpack_from(self.data, self.at)
        self.at += st.size
        return float(v) if res is Res.F32 else int(v)


def parse(data: bytes | bytearray) -> Parsed:
    """Every subframe of ``data``; ``ValueError`` on a truncated or unknown subframe
    (the no-op padding ends nothing)."""
    src = _In(bytes(data))
    writes: dict[int, float | int] = {}
    replies: dict[int, float | int] = {}
    reads: list[tuple[int, Res]] = []
    errors: list[tuple[int, int]] = []
    while src.at < len(src.data):
        head = src.byte()
        kind, res, n = head & 0xF0, Res(head >> 2 & 0x3), head & 0x3
        if head == PAD:
            continue
        if head in (0x30, 0x31):
            errors.append((src.varuint(), src.varuint()))
            continue
        if kind not in (0x00, 0x10, 0x20):
            raise ValueError(f"unknown subframe 0x{head:02x}")
        count = n or src.varuint()
        start = src.varuint()
        for i in range(count):
            reg = start + i
            if kind == 0x10:
                reads.append((reg, res))
            else:
                (writes if kind == 0x00 else replies)[reg] = from_raw(reg, res, src.value(res))
    return Parsed(writes, replies, reads, errors)


class Status(NamedTuple):
    """A device's reply to :data:`QUERY` (rev, rev/s, Nm, V, degC)."""

    mode: int
    position_rev: float
    velocity_rev_per_s: float
    torque_nm: float
    voltage_v: float
    temperature_c: float
    fault: int


def status(parsed: Parsed) -> Status:
    """The :class:`Status` of a reply; ``ValueError`` naming a register it lacks."""
    r = parsed.replies
    missing = [Reg(reg).name for reg, _ in QUERY if reg not in r]
    if missing:
        raise ValueError(f"reply without {', '.join(missing)}")
    return Status(int(r[Reg.MODE]), float(r[Reg.POSITION]), float(r[Reg.VELOCITY]),
                  float(r[Reg.TORQUE]), float(r[Reg.VOLTAGE]), float(r[Reg.TEMPERATURE]),
                  int(r[Reg.FAULT]))


def quantise(reg: int, res: Res, value: float) -> float:
    """``value`` as a register of that width carries it (float32, or the scaled integer)."""
    return float(from_raw(reg, res, _STRUCT[res].unpack(_STRUCT[res].pack(
        to_raw(reg, res, value)))[0]))


__all__ = [
    "FAULTS", "IDS", "PAD", "PREFIXES", "QUERY", "QUERY_COMPACT", "REPLY_REQUESTED", "Address",
    "Mode", "Parsed", "PositionCommand", "Reg", "Res", "Status", "arbitration_id",
    "fault_name", "from_raw", "padded", "parse", "position_frame", "quantise",
    "query_frame", "query_registers", "reply_frame", "split_id", "status", "stop_frame", "to_raw",
    "write_registers",
]
