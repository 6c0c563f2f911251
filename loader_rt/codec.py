"""Typed CAN frames: the feel computer <-> loader contract of ``dbc/control_loader.dbc``.

The only module that imports cantools. It loads the DBC once, checks it against
the dataclasses of :mod:`loader_rt.messages`, and compiles every message into
plain numbers (bit shift, mask, sign bit, scale, offset, raw limits) taken from
cantools' parsed :class:`cantools.database.can.Signal` objects, so the per-frame
path is a dict lookup plus integer arithmetic on one little-endian integer. The
E2E protection is AUTOSAR E2E Profile 1 from the compiled ``autosar-e2e``
package: CRC8-SAE-J1850 over the 16-bit data id and bytes 1..DLC-1 in byte 0,
alive counter 0..14 in the low nibble of byte 1.

Frames (GenMsgCycleTime = design rate of the 1 kHz three-axis profile; for the
on-change GradientCmd its refresh period)::

    name                  id     DLC  cycle   sender        streamed in
    LoaderState_<Axis>    0x10a  8    1 ms    Loader        any mode
    GradientCmd_<Axis>    0x11a  8    20 ms   FeelComputer  gradient
    ForceCmd_<Axis>       0x12a  4    1 ms    FeelComputer  legacy
    GradientCentre_<Axis> 0x13a  4    10 ms   FeelComputer  gradient
    Control_<Axis>        0x30a  2    20 ms   FeelComputer  any mode
    FeelTiming            0x380  8    10 ms   FeelComputer  any mode
    FeelConfig            0x381  8    1000 ms FeelComputer  any mode

with ``a`` = 0, 1, 2 for Pitch, Roll, Yaw and E2E data id = 0x1000 + frame id.

Bit budget. Profile 1 leaves 52 payload bits in an 8-byte frame. The gradient
command ``F = K (x - x0) + b x' + F_ff`` needs x0 over +/-0.3 m at 10 um
(16 bit) and F_ff over +/-500 N at 0.05 N (15 bit); even a coarse K (1 N/m up
to 20000 N/m, 15 bit) and b (1 N s/m up to 2000 N s/m, 11 bit) make 57 bits,
and the resolutions used (K 20 bit signed at 0.05 N/m, b 17 bit at 0.02 N s/m,
x0 20 bit at 1 um) make 72. Hence GradientCmd carries K, b, F_ff (52 bits, full)
and x0 travels in GradientCentre at the trim rate.

The cycle times are the contract's fastest rates (GradientCmd: its refresh). A
feel computer at frame period T sends its per-frame messages every T and a
message of cycle time c every ``max(1, round(c / T))`` frames
(:func:`loader_rt.config.frames_every`); it declares T in ``FeelConfig``, so a monitor judges
periods against the declared rate. GradientCmd goes out on change (at most every
``gradient_min_period_s``) and at least every 20 ms; LoaderState at
``loader.state_period_s`` (default one per frame).

Bus load, 1 Mbit/s, three axes, 11-bit ids: a frame is 47 + 8 DLC bits
unstuffed plus at most floor((34 + 8 DLC - 1) / 4) stuff bits (DLC 8: 111/135,
DLC 4: 79/95, DLC 2: 63/75). At the DBC's cycle times (GradientCmd at its
refresh), gradient mode, FeelConfig at 1 Hz
included, 39.4 % unstuffed, 47.9 % worst-case stuffing (52.1 % headroom); legacy
mode 59.1 % / 71.5 %. Streaming both command
kinds at once would need 63.1 % / 76.4 % (:meth:`Contract.bus_load` recomputes
these from the DBC). What a configuration puts on the bus, with its own rates
(LoaderState period, GradientCmd's worst on-change rate), is
:class:`loader_rt.rates.RatePlan` (its ``budget``), checked at start-up against
``bus.load_limit``.
"""

from __future__ import annotations

import enum
import functools
import math
import operator
import typing
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cantools
from e2e.p01 import e2e_p01_check, e2e_p01_protect

from loader_rt.config import frames_every
from loader_rt.e2e import P01Config, P01Receiver, P01Status
from loader_rt.errors import CodecError
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)

REJECT_KINDS = ("unknown_id", "length", "crc", "counter", "range", "repeated", "sequence",
                "conflict")
"""Keys of :attr:`Codec.rejected`: one per :class:`FrameError` subclass, plus the
E2E P01 receiver's verdicts on frames that pass the CRC (:meth:`Codec.receive`):
``repeated`` (counter unchanged, same content: not new data), ``sequence``
(counter out of the accepted window: a replay, a second sender or a long gap) and
``conflict`` (counter unchanged but other content: two senders on one id, the one
thing a counter proves)."""

E2E_FAILURE_KINDS = frozenset({"length", "crc", "counter", "range", "repeated", "sequence",
                               "conflict"})
"""Rejections on a protected frame that count as E2E failures for a watchdog."""

CRC_SIGNAL = "Crc"
COUNTER_SIGNAL = "AliveCounter"
E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})
P01_COUNTER_MODULUS = 15
"""Profile 1 alive counters run 0..14; 15 is invalid."""

# The binding between DBC message kinds and the typed messages: DBC message name
# (before the ``_<Axis>`` suffix) -> dataclass and field -> signal name. Bit
# positions, scales and limits all come from the DBC.
_BINDINGS: dict[str, tuple[type[Message], dict[str, str]]] = {
    "LoaderState": (LoaderState, {
        "position_m": "Position", "velocity_m_per_s": "Velocity", "force_n": "Force",
        "engaged": "Engaged", "mode": "Mode", "fault": "Fault",
        "watchdog_latched": "WatchdogLatched"}),
    "ForceCmd": (ForceCommand, {"force_n": "Force"}),
    "GradientCmd": (GradientCommand, {
        "gradient_n_per_m": "Gradient", "damping_n_s_per_m": "Damping",
        "offset_force_n": "OffsetForce"}),
    "GradientCentre": (CentreCommand, {"centre_m": "Centre"}),
    "Control": (ControlCommand, {"request": "Request", "mode": "Mode"}),
    "FeelTiming": (FeelTiming, {
        "frame_counter": "FrameCounter", "wake_latency_us": "WakeLatency",
        "compute_us": "ComputeTime", "overruns": "Overruns", "missed": "Missed"}),
    "FeelConfig": (FeelConfig, {
        "frame_period_s": "FramePeriod", "mode": "Mode", "pitch": "Pitch", "roll": "Roll",
        "yaw": "Yaw", "state_period_s": "StatePeriod", "stopped": "Stopped"}),
}

_FLOAT, _BOOL, _ENUM, _INT, _WRAP = range(5)


# --------------------------------------------------------------------------- errors
class FrameError(CodecError):
    """A frame was rejected (decode) or a value cannot be encoded.

    ``kind`` is one of :data:`REJECT_KINDS`; the message is one line naming the
    DBC message and what was wrong.
    """

    kind: typing.ClassVar[str] = ""

    def __init__(self, message: str, *, frame_id: int | None = None) -> None:
        super().__init__(message)
        self.frame_id = frame_id


class UnknownIdError(FrameError):
    """No DBC message has this arbitration id (or it is an extended id)."""

    kind = "unknown_id"


class LengthError(FrameError):
    """The frame's length differs from the DBC message length."""

    kind = "length"


class CrcError(FrameError):
    """The E2E Profile 1 CRC does not match (corrupt frame or wrong data id)."""

    kind = "crc"


class CounterError(FrameError):
    """Alive counter repeated (stale frame) or invalid (15)."""

    kind = "counter"


class RangeError(FrameError):
    """A raw value lies outside its signal's [min, max] (decode), or a physical
    value cannot be represented (encode without ``clip``)."""

    kind = "range"


# --------------------------------------------------------------------------- public records
class Reception(typing.NamedTuple):
    """What :meth:`Codec.receive` made of one frame."""

    message: Message | None
    """The decoded message, or None if the frame was rejected."""
    status: P01Status | None
    """The E2E P01 receiver's verdict (None for a message without E2E, or a frame
    rejected before the check: unknown id, length)."""
    kind: str | None
    """The :data:`REJECT_KINDS` key if rejected, else None."""
    usable: bool
    """True if the data is new, valid and in sequence (may drive a stick)."""


@dataclass(frozen=True, slots=True)
class MessageInfo:
    """One DBC message as the rest of loader-rt sees it."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    sender: str
    has_e2e: bool
    axis: Axis | None
    message_type: type[Message]
    data_id: int | None
    """E2E Profile 1 data id, None without E2E."""
    streamed_in: CommandMode | None
    """Command mode in which the frame is streamed; None = in every mode."""
    receivers: tuple[str, ...]
    own_period_s: float | None = None
    """A frame the other node sends at a period of its own, whatever the frame period
    (a drive's configured message rate): the budget takes it as it is. None in the DBC:
    its LoaderState comes at the state period, the rest as the rate plan decimates."""


@dataclass(frozen=True, slots=True)
class FrameCheck:
    """Stateless verdict of :meth:`Codec.inspect` (for the monitor)."""

    name: str
    frame_id: int
    counter: int | None
    """Alive counter in the frame; None without E2E or if too short to hold one."""
    crc_ok: bool | None
    """E2E check over the bytes received; None without E2E or if too short."""
    length_ok: bool


def frame_bits(dlc: int, *, worst_case: bool = False) -> int:
    """Bits a classic CAN data frame with an 11-bit id occupies on the bus.

    Parameters
    ----------
    dlc
        Data length 0..8 bytes.
    worst_case
        Add the worst-case number of stuff bits.

    Returns
    -------
    int
        ``47 + 8 dlc`` (SOF to the 3-bit interframe space), plus
        ``floor((34 + 8 dlc - 1) / 4)`` stuff bits in the worst case.
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc must be 0..8 for classic CAN, got {dlc!r}")
    bits = 47 + 8 * dlc
    if worst_case:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


FEEL_SENDER = "FeelComputer"
"""The DBC node that declares its frame period (FeelConfig)."""


def unwrap_counter(total: int, raw: int, modulus: int) -> int:
    """Cumulative count from a counter sent modulo ``modulus`` (FeelTiming's counters).

    Parameters
    ----------
    total
        The unwrapped count so far (0 before the first frame).
    raw
        The value just received, ``0 <= raw < modulus``.
    modulus
        What the counter is sent modulo, see :meth:`Codec.counter_modulus`.

    Returns
    -------
    int
        The smallest count ``>= total`` that is congruent to ``raw``: exact as long
        as fewer than ``modulus`` counts happened between the two frames.
    """
    return total + (raw - total) % modulus


# --------------------------------------------------------------------------- compiled tables
class FieldDecoder(typing.NamedTuple):
    """How one field is read from the frame's little-endian integer (compiled once)."""

    shift: int
    """Start bit (cantools ``Signal.start``)."""
    mask: int
    sign_bit: int
    """``1 << (length - 1)`` for a signed signal, 0 for unsigned."""
    raw_lo: int
    raw_hi: int
    """Raw limits: the DBC's [min|max] intersected with what the bits can hold."""
    scale: float
    offset: float
    table: tuple[object, ...] | None
    """bool/enum value per raw value ``raw_lo..raw_hi``; None for numbers."""


class FieldEncoder(typing.NamedTuple):
    """How one field is written into the frame (compiled once)."""

    field: str
    shift: int
    mask: int
    raw_lo: int
    raw_hi: int
    scale: float
    offset: float
    kind: int
    """``_FLOAT``, ``_BOOL``, ``_ENUM``, ``_INT`` or ``_WRAP`` (a wrapping counter)."""


@dataclass(frozen=True, slots=True)
class _Frame:
    info: MessageInfo
    cls: type[Message]
    make: Callable[..., Message]
    """The dataclass constructor, typed for positional field values."""
    prefix: tuple[Axis, ...]
    data_id: int  # -1 without E2E
    decoder: tuple[FieldDecoder, ...]
    """One per field, in field order (unpacked positionally on the frame path)."""
    encoder: tuple[FieldEncoder, ...]
    """One per field, in field order."""
    limits: dict[str, str]
    """field -> human-readable physical range, for error messages."""
    values_of: Callable[[Message], tuple[object, ...]]
    """The message's field values in encoder order (one C-level attribute getter)."""


@dataclass(frozen=True, slots=True)
class _Compiled:
    by_id: dict[int, _Frame]
    by_key: dict[tuple[type[Message], Axis | None], _Frame]
    bitrate: int


def _attr(owner: typing.Any, name: str) -> typing.Any:
    specifics = getattr(owner, "dbc", None)
    if specifics is None or name not in specifics.attributes:
        return None
    return specifics.attributes[name].value


def _enum_attr(db: typing.Any, msg: typing.Any, name: str) -> str | None:
    """Value of an ENUM attribute as its label (cantools stores the index)."""
    value = _attr(msg, name)
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    if definition is None:
        return None
    if value is None:
        value = definition.default_value
    if isinstance(value, int) and definition.choices:
        return str(definition.choices[value])
    return None if value is None else str(value)


def _compile_signal(msg: typing.Any, sig: typing.Any, field: str,
                    hint: typing.Any, wraps: bool) -> tuple[FieldDecoder, FieldEncoder, str]:
    where = f"DBC message {msg.name} signal {sig.name}"
    if sig.byte_order != "little_endian":
        raise CodecError(f"{where}: only little-endian (Intel) signals are supported")
    if sig.is_float:
        raise CodecError(f"{where}: float signals are not supported; use a scaled integer")
    n = sig.length
    mask = (1 << n) - 1
    sign = 1 << (n - 1) if sig.is_signed else 0
    rep_lo, rep_hi = (-sign, sign - 1) if sig.is_signed else (0, mask)
    scale, offset = sig.scale, sig.offset
    lo = rep_lo if sig.minimum is None else max(rep_lo, math.ceil((sig.minimum - offset) / scale - 1e-6))
    hi = rep_hi if sig.maximum is None else min(rep_hi, math.floor((sig.maximum - offset) / scale + 1e-6))
    unit = sig.unit or ""
    limits = f"{lo * scale + offset:g}..{hi * scale + offset:g} {unit}".rstrip()
    table: tuple[object, ...] | None = None
    if hint is float:
        kind, scale, offset = _FLOAT, float(scale), float(offset)
    else:
        if scale != 1 or offset != 0:
            raise CodecError(f"{where}: field {field} is {hint.__name__}, so scale must be 1, offset 0")
        scale, offset = 1, 0
        if hint is bool:
            kind = _BOOL
            table = tuple(bool(r) for r in range(lo, hi + 1))
        elif isinstance(hint, type) and issubclass(hint, enum.IntEnum):
            kind = _ENUM
            try:
                table = tuple(hint(r) for r in range(lo, hi + 1))
            except ValueError:
                raise CodecError(f"{where}: raw range {lo}..{hi} has values that are not "
                                 f"{hint.__name__} members; narrow [min|max]") from None
        elif hint is int:
            kind = _WRAP if wraps else _INT
        else:
            raise CodecError(f"{where}: field {field} has unsupported type {hint!r}")
    start = sig.start
    decode = FieldDecoder(start, mask, sign, lo, hi, scale, offset, table)
    encode = FieldEncoder(field, start, mask, lo, hi, scale, offset, kind)
    return decode, encode, limits


def _message_axis(msg: typing.Any, cls: type, axis_name: str,
                  hints: dict[str, typing.Any]) -> Axis | None:
    """The axis a DBC message's name suffix gives (``_Pitch``), checked against its type."""
    axis: Axis | None = None
    if axis_name:
        try:
            axis = Axis[axis_name.upper()]
        except KeyError:
            raise CodecError(f"DBC message {msg.name}: unknown axis suffix {axis_name!r}") from None
    if (axis is None) == ("axis" in hints):
        raise CodecError(f"DBC message {msg.name}: {cls.__name__} and the name disagree on the axis")
    return axis


def _e2e_data_id(db: typing.Any, msg: typing.Any, signals: dict[str, typing.Any]) -> int:
    """The message's E2E Profile 1 data id, -1 without E2E (its layout checked)."""
    profile = _enum_attr(db, msg, "E2EProfile")
    if profile not in (None, "None", "P01"):
        raise CodecError(f"DBC message {msg.name}: unsupported E2E profile {profile!r}")
    if profile != "P01":
        return -1
    crc, counter = signals.get(CRC_SIGNAL), signals.get(COUNTER_SIGNAL)
    if (crc is None or counter is None or (crc.start, crc.length) != (0, 8)
            or (counter.start, counter.length) != (8, 4)):
        raise CodecError(f"DBC message {msg.name}: E2E P01 needs {CRC_SIGNAL} at bits 0..7 "
                         f"and {COUNTER_SIGNAL} at bits 8..11")
    data_id = _attr(msg, "E2EDataId")
    if not isinstance(data_id, int) or not 0 <= data_id <= 0xFFFF:
        raise CodecError(f"DBC message {msg.name}: E2EDataId must be set to 0..65535")
    return data_id


def _values_getter(fields: list[str]) -> Callable[[Message], tuple[object, ...]]:
    """A message's field values in encoder order, as one tuple."""
    if len(fields) > 1:
        return operator.attrgetter(*fields)
    if fields:  # attrgetter of one name returns the value itself
        one = operator.attrgetter(fields[0])
        return lambda m: (one(m),)
    return lambda m: ()


def _compile_message(db: typing.Any, msg: typing.Any) -> _Frame:
    kind_name, _, axis_name = msg.name.partition("_")
    if kind_name not in _BINDINGS:
        raise CodecError(f"DBC message {msg.name} has no binding to a loader_rt.messages type")
    cls, binding = _BINDINGS[kind_name]
    hints = typing.get_type_hints(cls)
    axis = _message_axis(msg, cls, axis_name, hints)
    signals = {s.name: s for s in msg.signals}
    data_id = _e2e_data_id(db, msg, signals)
    has_e2e = data_id >= 0
    payload = set(signals) - (E2E_SIGNALS if has_e2e else set())
    if payload != set(binding.values()):
        raise CodecError(f"DBC message {msg.name}: signals {sorted(payload)} do not match the "
                         f"{cls.__name__} binding {sorted(binding.values())}")
    decoder: list[FieldDecoder] = []
    encoder: list[FieldEncoder] = []
    limits: dict[str, str] = {}
    for field in [f for f in hints if f != "axis"]:
        sig = signals[binding[field]]
        wraps = _enum_attr(db, sig, "CounterWraps") == "Yes" if sig.dbc else False
        dec, enc, lim = _compile_signal(msg, sig, field, hints[field], wraps)
        decoder.append(dec)
        encoder.append(enc)
        limits[field] = lim
    streamed = _enum_attr(db, msg, "StreamedInMode")
    info = MessageInfo(
        name=msg.name, frame_id=msg.frame_id, length=msg.length,
        cycle_time_s=None if not msg.cycle_time else msg.cycle_time / 1000.0,
        sender=msg.senders[0] if msg.senders else "",
        has_e2e=has_e2e, axis=axis, message_type=cls,
        data_id=data_id if has_e2e else None,
        streamed_in=None if streamed in (None, "Any") else CommandMode[streamed.upper()],
        receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})))
    values_of = _values_getter([e.field for e in encoder])
    return _Frame(info=info, cls=cls, make=cls, prefix=() if axis is None else (axis,), data_id=data_id,
                  decoder=tuple(decoder), encoder=tuple(encoder), limits=limits,
                  values_of=values_of)


@functools.lru_cache(maxsize=8)
def _compile(dbc_text: str) -> _Compiled:
    try:
        db = typing.cast(cantools.database.can.Database,
                         cantools.database.load_string(dbc_text, database_format="dbc", strict=True))
    except Exception as err:  # cantools raises several unrelated types on a bad file
        raise CodecError(f"the DBC does not load in cantools strict mode: {err}") from err
    by_id: dict[int, _Frame] = {}
    by_key: dict[tuple[type[Message], Axis | None], _Frame] = {}
    for msg in db.messages:
        if msg.is_extended_frame or msg.is_fd or msg.is_multiplexed() or msg.length > 8:
            raise CodecError(f"DBC message {msg.name}: only classic (at most 8 bytes), "
                             "standard-id, non-multiplexed frames are supported")
        frame = _compile_message(db, msg)
        by_id[msg.frame_id] = frame
        by_key[(frame.cls, frame.info.axis)] = frame
    bitrate = _attr(db, "Baudrate")
    return _Compiled(by_id=by_id, by_key=by_key,
                     bitrate=bitrate if isinstance(bitrate, int) else 1_000_000)


def default_dbc_text() -> str:
    """Text of the packaged ``loader_rt/data/control_loader.dbc``."""
    return (resources.files("loader_rt") / "data" / "control_loader.dbc").read_text("utf-8")


# --------------------------------------------------------------------------- contract
class Contract:
    """The immutable contract of a DBC: messages, layouts, cycle times, bus-load bits.

    Shared by every node (compiled once per distinct DBC text); it holds no
    state. The per-node E2E channel state (alive counters, P01 receivers,
    accept/reject tallies) lives in :class:`Codec`, which classifies every
    received frame through :meth:`Codec.receive`, so the daemon, the virtual
    loader and the monitor judge a frame by the same rule.

    Parameters
    ----------
    dbc_path
        DBC file to use instead of the packaged one.
    """

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        text = default_dbc_text() if dbc_path is None else Path(dbc_path).read_text("utf-8")
        self._compiled = _compile(text)
        self._by_id = self._compiled.by_id
        self._by_key = self._compiled.by_key

    # ---------------------------------------------------------------- lookups
    def frame_id(self, message_type: type[Message], axis: Axis | None = None) -> int:
        """Arbitration id of a message kind (and axis, for per-axis kinds).

        Raises :class:`CodecError` if the DBC has no such message.
        """
        frame = self._by_key.get((message_type, axis))
        if frame is None:
            where = message_type.__name__ + ("" if axis is None else f" axis {axis.label}")
            raise CodecError(f"the DBC has no message for {where}")
        return frame.info.frame_id

    def _frame(self, arb_id: int) -> _Frame:
        frame = self._by_id.get(arb_id)
        if frame is None:
            raise UnknownIdError(f"frame id 0x{arb_id:x} is not in the DBC", frame_id=arb_id)
        return frame

    def message_name(self, arb_id: int) -> str:
        """DBC name of a frame id, e.g. ``"LoaderState_Pitch"``; UnknownIdError if none."""
        return self._frame(arb_id).info.name

    def cycle_time_s(self, arb_id: int) -> float | None:
        """DBC GenMsgCycleTime of a frame id in seconds (None if not cyclic)."""
        return self._frame(arb_id).info.cycle_time_s

    def counter_modulus(self, message_type: type[Message], field: str) -> int | None:
        """Modulus a wrapping counter field is sent with (``CounterWraps`` in the DBC).

        ``FeelTiming.frame_counter`` is sent modulo 65536, ``overruns`` and
        ``missed`` modulo 64; None for a field that does not wrap.
        """
        frame = next((f for (cls, _), f in self._by_key.items() if cls is message_type), None)
        if frame is None:
            raise CodecError(f"the DBC has no message for {message_type.__name__}")
        for name, _, mask, _, _, _, _, kind in frame.encoder:
            if name == field:
                return mask + 1 if kind == _WRAP else None
        raise CodecError(f"{message_type.__name__} has no field {field!r}")

    def messages(self) -> list[MessageInfo]:
        """Every DBC message, in frame-id order."""
        return [self._by_id[i].info for i in sorted(self._by_id)]

    def bus_load(self, mode: CommandMode | None = None, *, worst_case: bool = False,
                 bitrate_bit_per_s: float | None = None) -> float:
        """Fraction of the bus the declared cycle times occupy.

        Parameters
        ----------
        mode
            Count only frames streamed in this command mode (``StreamedInMode``);
            None counts every declared cyclic frame (both command kinds).
        worst_case
            Count worst-case bit stuffing (see :func:`frame_bits`).
        bitrate_bit_per_s
            Bus bit rate; default the DBC's ``Baudrate`` (1 Mbit/s).

        Returns
        -------
        float
            Bus load as a fraction (1.0 = saturated).
        """
        bitrate = self._compiled.bitrate if bitrate_bit_per_s is None else bitrate_bit_per_s
        bits_per_s = sum(frame_bits(m.length, worst_case=worst_case) / m.cycle_time_s
                         for m in self.messages()
                         if m.cycle_time_s and (mode is None or m.streamed_in in (None, mode)))
        return bits_per_s / bitrate

    def quantiser(self, message_type: type[Message], field: str,
                  axis: Axis | None = None) -> Callable[[float], float]:
        """The value a receiver decodes when ``field`` is sent as ``x`` (``clip=True``).

        Exactly the codec's arithmetic: ``raw = round((x - offset) / scale)``,
        saturated at the signal's raw limits (an infinity at the limit of its sign),
        decoded as ``raw * scale + offset``. The simulated world records its
        loader-rate traces from the plant with it, bit-identical to decoding a
        ``LoaderState`` frame of every sample.

        Raises
        ------
        CodecError
            No DBC message for this type and axis, or ``field`` is not a number.
        """
        frame = self._by_key.get((message_type, axis))
        if frame is None:
            raise CodecError(f"the DBC has no message for {message_type.__name__} {axis!r}")
        enc = next((e for e in frame.encoder if e.field == field), None)
        if enc is None or enc.kind != _FLOAT:
            raise CodecError(f"{frame.info.name} has no numeric field {field!r}")
        lo, hi, scale, offset = enc.raw_lo, enc.raw_hi, enc.scale, enc.offset

        def quantise(x: float) -> float:
            try:
                raw = round((x - offset) / scale)
            except (OverflowError, ValueError):
                if math.isnan(x):
                    raise CodecError(f"{frame.info.name}: {field} is NaN") from None
                raw = hi if x > 0 else lo
            raw = lo if raw < lo else hi if raw > hi else raw
            return raw * scale + offset

        return quantise

    def info(self, arb_id: int, *, is_extended_id: bool = False) -> MessageInfo | None:
        """The DBC message of a frame id, None if unknown (extended ids never match)."""
        frame = None if is_extended_id else self._by_id.get(arb_id)
        return None if frame is None else frame.info

    def expected_period_s(self, arb_id: int, declared: FeelConfig | None) -> float | None:
        """Period at which ``arb_id`` is due, given the feel computer's announcement.

        The feel computer's messages: every ``frames_every(cycle, T)`` frames of
        its declared frame period T. ``LoaderState``: the period at which the feel
        computer consumes it (``state_period_s``), never faster than the DBC cycle.
        Without an announcement (or for any other message): the DBC cycle time;
        None if the message is not cyclic.
        """
        info = self._frame(arb_id).info
        cycle = info.cycle_time_s
        if not cycle or declared is None:
            return cycle
        if info.sender == FEEL_SENDER:
            return frames_every(cycle, declared.frame_period_s) * declared.frame_period_s
        if info.message_type is LoaderState:
            return max(cycle, declared.state_period_s)
        return cycle

    def inspect(self, arb_id: int, data: bytes | bytearray | memoryview) -> FrameCheck:
        """Stateless check of a frame for the monitor; never raises on a known id.

        Raises
        ------
        UnknownIdError
            The id is not in the DBC (not counted in :attr:`rejected`).
        """
        frame = self._frame(arb_id)
        counter: int | None = None
        crc_ok: bool | None = None
        if frame.data_id >= 0 and len(data) >= 2:
            counter = data[1] & 0x0F
            crc_ok = bool(e2e_p01_check(bytearray(data), frame.data_id))
        return FrameCheck(name=frame.info.name, frame_id=arb_id, counter=counter,
                          crc_ok=crc_ok, length_ok=len(data) == frame.info.length)

    def follows_declaration(self, arb_id: int) -> bool:
        """True if :meth:`expected_period_s` depends on the FeelConfig announcement."""
        info = self._frame(arb_id).info
        return bool(info.cycle_time_s) and (info.sender == FEEL_SENDER
                                            or info.message_type is LoaderState)


# --------------------------------------------------------------------------- codec
class Codec:
    """Encode and decode the typed messages as DBC frames, with E2E protection.

    One instance per node (and, in the monitor, per bus channel): the E2E channel
    state (transmit alive counters, P01 receivers, counter history, accept/reject
    tallies) over a shared immutable :class:`Contract` (its lookups are repeated here
    for the common ones; the rest, e.g. ``bus_load``, via :attr:`contract`). Not
    thread-safe; use it from one task.

    Parameters
    ----------
    dbc_path
        DBC file to use instead of the packaged one (parsed and compiled once
        per distinct text).
    e2e
        The E2E Profile 1 receiver parameters of this node.
    contract
        A :class:`Contract` to share instead of ``dbc_path``.
    """

    def __init__(self, dbc_path: str | Path | None = None, *,
                 e2e: P01Config | None = None, contract: Contract | None = None) -> None:
        if contract is not None and dbc_path is not None:
            raise CodecError("give a DBC path or a contract, not both")
        self.contract = contract if contract is not None else Contract(dbc_path)
        """The immutable part (shared; see :class:`Contract`)."""
        self._by_id = self.contract._by_id
        self._by_key = self.contract._by_key
        self._tx_counter: dict[int, int] = {}
        self._rx_counter: dict[int, int] = {}
        self.accepted = 0
        """Frames decoded and returned (including those after a counter jump)."""
        self.counter_jumps = 0
        """Frames lost in total, as seen from alive-counter jumps."""
        self.rejected: dict[str, int] = dict.fromkeys(REJECT_KINDS, 0)
        """Rejected frames per :data:`REJECT_KINDS` kind."""
        self._e2e_config = e2e or P01Config()
        self._usable = self._e2e_config.usable
        self._receivers: dict[int, P01Receiver] = {}
        self._last_data: dict[int, bytes] = {}
        self.syncing = 0
        """Frames that passed every check but arrived while the P01 receiver was
        (re-)synchronising (INITIAL, SYNC): valid, not yet trusted."""

    # ---------------------------------------------------------------- contract lookups
    def frame_id(self, message_type: type[Message], axis: Axis | None = None) -> int:
        """See :meth:`Contract.frame_id`."""
        return self.contract.frame_id(message_type, axis)

    def _frame(self, arb_id: int) -> _Frame:
        return self.contract._frame(arb_id)

    def message_name(self, arb_id: int) -> str:
        """See :meth:`Contract.message_name`."""
        return self.contract.message_name(arb_id)

    def cycle_time_s(self, arb_id: int) -> float | None:
        """See :meth:`Contract.cycle_time_s`."""
        return self.contract.cycle_time_s(arb_id)

    def counter_modulus(self, message_type: type[Message], field: str) -> int | None:
        """See :meth:`Contract.counter_modulus`."""
        return self.contract.counter_modulus(message_type, field)

    def messages(self) -> list[MessageInfo]:
        """See :meth:`Contract.messages`."""
        return self.contract.messages()

    def quantiser(self, message_type: type[Message], field: str,
                  axis: Axis | None = None) -> Callable[[float], float]:
        """See :meth:`Contract.quantiser`."""
        return self.contract.quantiser(message_type, field, axis)

    # ---------------------------------------------------------------- encode
    def encode(self, msg: Message, *, clip: bool = False) -> tuple[int, bytes]:
        """Frame id and bytes of a typed message, with alive counter and E2E CRC.

        Parameters
        ----------
        msg
            Any :mod:`loader_rt.messages` dataclass.
        clip
            Saturate out-of-range values at the signal limits instead of raising.

        Returns
        -------
        tuple[int, bytes]
            Arbitration id and payload.

        Raises
        ------
        RangeError
            A value outside its signal's range (or NaN), unless ``clip``.
        CodecError
            No DBC message for this type and axis.
        """
        frame = self._by_key.get((type(msg), getattr(msg, "axis", None)))
        if frame is None:
            raise CodecError(f"the DBC has no message for {msg!r}")
        return self._encode(frame, frame.values_of(msg), clip)

    def encode_values(self, message_type: type[Message], axis: Axis | None,
                      values: typing.Sequence[object], *, clip: bool = False) -> tuple[int, bytes]:
        """:meth:`encode` of ``message_type(axis, *values)`` without building the message
        (a node that sends a state every sample): the same bytes.

        ``values`` are the message's fields after ``axis``, in field order.
        """
        frame = self._by_key.get((message_type, axis))
        if frame is None:
            raise CodecError(f"the DBC has no message for {message_type.__name__} {axis!r}")
        if len(values) != len(frame.encoder):
            raise CodecError(f"{frame.info.name}: {len(values)} values for "
                             f"{len(frame.encoder)} fields")
        return self._encode(frame, values, clip)

    def _encode(self, frame: _Frame, values: typing.Iterable[object],
                clip: bool) -> tuple[int, bytes]:
        v = 0
        for x, (field, shift, mask, lo, hi, scale, offset, kind) in zip(values, frame.encoder, strict=False):
            if kind == _FLOAT:
                try:
                    raw = round((x - offset) / scale)  # type: ignore[operator]
                except (OverflowError, ValueError):  # inf, nan
                    raw = self._non_finite(frame, field, x, lo, hi, clip)  # type: ignore[arg-type]
            elif kind == _WRAP:
                raw = int(x)  # type: ignore[call-overload]
                if raw >= 0:
                    raw &= mask
            else:
                raw = int(x)  # type: ignore[call-overload]
            if raw < lo or raw > hi:
                if not clip:
                    raise RangeError(f"{frame.info.name}: {field} = {x!r} outside "
                                     f"{frame.limits[field]} (encode with clip=True to saturate)",
                                     frame_id=frame.info.frame_id)
                raw = lo if raw < lo else hi
            v |= (raw & mask) << shift
        arb_id = frame.info.frame_id
        if frame.data_id < 0:
            return arb_id, v.to_bytes(frame.info.length, "little")
        counter = self._tx_counter.get(arb_id, 0)
        self._tx_counter[arb_id] = (counter + 1) % P01_COUNTER_MODULUS
        buf = bytearray((v | counter << 8).to_bytes(frame.info.length, "little"))
        e2e_p01_protect(buf, frame.data_id, increment_counter=False)
        return arb_id, bytes(buf)

    @staticmethod
    def _non_finite(frame: _Frame, field: str, x: float, lo: int, hi: int, clip: bool) -> int:
        if clip and not math.isnan(x):
            return hi if x > 0 else lo
        raise RangeError(f"{frame.info.name}: {field} = {x!r} is not a finite number",
                         frame_id=frame.info.frame_id)

    # ---------------------------------------------------------------- decode
    def _reject(self, err: FrameError) -> typing.NoReturn:
        self.rejected[err.kind] += 1
        raise err

    def _checked(self, arb_id: int, data: bytes | bytearray | memoryview,
                 is_extended_id: bool, is_fd: bool = False) -> _Frame:
        """The frame's compiled layout after the stateless checks: known standard id,
        classic frame, length, valid counter value, CRC (raises the matching
        :class:`FrameError`; an FD frame is not the DBC's, whatever its id)."""
        frame = self._by_id.get(arb_id)
        if frame is None or is_extended_id or is_fd:
            what = " (extended)" if is_extended_id else " (CAN FD: the DBC is classic)" \
                if is_fd else ""
            self._reject(UnknownIdError(f"frame id 0x{arb_id:x}{what} is not in the DBC",
                                        frame_id=arb_id))
        info = frame.info
        if len(data) != info.length:
            self._reject(LengthError(f"{info.name} (0x{arb_id:x}): {len(data)} bytes, "
                                     f"the DBC says {info.length}", frame_id=arb_id))
        if frame.data_id >= 0:
            if data[1] & 0x0F >= P01_COUNTER_MODULUS:
                self._reject(CounterError(f"{info.name} (0x{arb_id:x}): alive counter 15 is "
                                          "invalid in E2E Profile 1", frame_id=arb_id))
            if not e2e_p01_check(bytearray(data), frame.data_id):
                self._reject(CrcError(f"{info.name} (0x{arb_id:x}): E2E P01 CRC mismatch "
                                      f"(data id 0x{frame.data_id:04x})", frame_id=arb_id))
        return frame

    def _values(self, frame: _Frame, data: bytes | bytearray | memoryview) -> Message:
        v = int.from_bytes(data, "little")
        out: list[object] = [*frame.prefix]
        for shift, mask, sign, lo, hi, scale, offset, table in frame.decoder:
            raw = (v >> shift) & mask
            if raw & sign:
                raw -= sign << 1
            if raw < lo or raw > hi:
                self._reject(self._range_error(frame, len(out) - len(frame.prefix), raw))
            out.append(raw * scale + offset if table is None else table[raw - lo])
        self.accepted += 1
        return frame.make(*out)

    def decode(self, arb_id: int, data: bytes | bytearray | memoryview, *,
               is_extended_id: bool = False, is_fd: bool = False) -> Message:
        """Validated typed message from a received frame (lenient on sequence).

        Checks, in order: known standard id, length, E2E alive counter valid and
        CRC, counter not repeated, every raw value inside its signal's range.
        Every rejection is counted in :attr:`rejected`; a counter jump (frames
        lost) still returns the message and adds the lost frames to
        :attr:`counter_jumps`. For tools and recorders; a node whose data drives
        a stick uses :meth:`receive`, which applies the E2E P01 receiver.

        Raises
        ------
        UnknownIdError, LengthError, CrcError, CounterError, RangeError
            All subclasses of :class:`FrameError`.
        """
        frame = self._checked(arb_id, data, is_extended_id, is_fd)
        if frame.data_id >= 0:
            counter = data[1] & 0x0F
            last = self._rx_counter.get(arb_id)
            if last is not None:
                delta = (counter - last) % P01_COUNTER_MODULUS
                if delta == 0:
                    self._reject(CounterError(f"{frame.info.name} (0x{arb_id:x}): alive counter "
                                              f"{counter} repeated (stale frame)", frame_id=arb_id))
                self.counter_jumps += delta - 1
            # the CRC vouches for the counter, so a range error below is not a lost frame
            self._rx_counter[arb_id] = counter
        return self._values(frame, data)

    def receiver(self, arb_id: int) -> P01Receiver:
        """The E2E P01 receiver state of a frame id (created on first use)."""
        rx = self._receivers.get(arb_id)
        if rx is None:
            rx = self._receivers[arb_id] = P01Receiver(self._e2e_config)
        return rx

    def receive(self, arb_id: int, data: bytes | bytearray | memoryview, *,
                is_extended_id: bool = False, is_fd: bool = False) -> Reception:
        """Judge one received frame as a safety receiver does; never raises.

        The stateless checks of :meth:`decode` (id, length, counter value, CRC),
        then the E2E Profile 1 receiver state machine of this id
        (:class:`loader_rt.e2e.P01Receiver`), then the signal ranges. Rejections
        are counted in :attr:`rejected` (``repeated`` and ``sequence`` from the
        receiver); frames that arrive while it re-synchronises are returned with
        their status (not :attr:`Reception.usable`) and counted in :attr:`syncing`.
        """
        try:
            frame = self._checked(arb_id, data, is_extended_id, is_fd)
        except FrameError as err:
            if err.kind in ("crc", "counter"):
                self.receiver(arb_id).check(P01_COUNTER_MODULUS, False)
                return Reception(None, P01Status.WRONGCRC, err.kind, False)
            return Reception(None, None, err.kind, False)
        status: P01Status | None = None
        if frame.data_id >= 0:
            status = self.receiver(arb_id).check(data[1] & 0x0F, True)
            last = self._last_data.get(arb_id)
            if status is P01Status.REPEATED or status is P01Status.WRONGSEQUENCE:
                kind = "sequence"
                if status is P01Status.REPEATED:
                    kind = "repeated" if last == bytes(data) else "conflict"
                self._last_data[arb_id] = bytes(data)
                self.rejected[kind] += 1
                return Reception(None, status, kind, False)
            self._last_data[arb_id] = bytes(data)
            if status is P01Status.OKSOMELOST:
                self.counter_jumps += self._receivers[arb_id].lost_data
        try:
            msg = self._values(frame, data)
        except FrameError as err:
            return Reception(None, status, err.kind, False)
        usable = status is None or status is P01Status.OK or status in self._usable
        if not usable:
            self.syncing += 1
        return Reception(msg, status, None, usable)

    def no_new_data(self, arb_id: int) -> P01Status:
        """Tell the receiver of ``arb_id`` that a receive cycle passed without a frame."""
        return self.receiver(arb_id).no_new_data()

    @staticmethod
    def _range_error(frame: _Frame, index: int, raw: int) -> RangeError:
        field = frame.encoder[index][0]
        _, _, _, lo, hi, _, _, _ = frame.decoder[index]
        return RangeError(f"{frame.info.name} (0x{frame.info.frame_id:x}): {field} raw {raw} "
                          f"outside {lo}..{hi} ({frame.limits[field]})",
                          frame_id=frame.info.frame_id)

    def inspect(self, arb_id: int, data: bytes | bytearray | memoryview) -> FrameCheck:
        """See :meth:`Contract.inspect` (stateless)."""
        return self.contract.inspect(arb_id, data)

    def reset_counters(self) -> None:
        """Forget the receive-side alive-counter history (e.g. after a sender restart)."""
        self._rx_counter.clear()
        for rx in self._receivers.values():
            rx.reset()
