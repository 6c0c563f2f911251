"""Codec against cantools and against itself: hypothesis round trips and fuzzing.

The fast path is compiled from the DBC; cantools' own generic encode/decode of
the same DBC is the independent reference it must agree with bit for bit.
"""

from __future__ import annotations

import dataclasses
import enum
import typing
from pathlib import Path

import cantools
import pytest
from codec_reference import with_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from loader_rt.codec import Codec, FrameError
from loader_rt.errors import CodecError
from loader_rt.messages import (
    Axis,
    CentreCommand,
    ControlCommand,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)

DBC = Path(__file__).resolve().parents[1] / "dbc" / "control_loader.dbc"
DB = cantools.database.load_file(DBC, strict=True)
CODEC = Codec()
INFO = {(m.message_type, m.axis): m for m in CODEC.messages()}
TYPES = [LoaderState, ForceCommand, GradientCommand, CentreCommand, ControlCommand, FeelTiming]

# The field -> DBC signal binding, restated here so a renamed signal or field fails a test.
SIGNALS: dict[type, dict[str, str]] = {
    LoaderState: {"position_m": "Position", "velocity_m_per_s": "Velocity", "force_n": "Force",
                  "engaged": "Engaged", "mode": "Mode", "fault": "Fault",
                  "watchdog_latched": "WatchdogLatched"},
    ForceCommand: {"force_n": "Force"},
    GradientCommand: {"gradient_n_per_m": "Gradient", "damping_n_s_per_m": "Damping",
                      "offset_force_n": "OffsetForce"},
    CentreCommand: {"centre_m": "Centre"},
    ControlCommand: {"request": "Request", "mode": "Mode"},
    FeelTiming: {"frame_counter": "FrameCounter", "wake_latency_us": "WakeLatency",
                 "compute_us": "ComputeTime", "overruns": "Overruns", "missed": "Missed"},
}


def _field_strategy(hint: typing.Any, sig: typing.Any) -> st.SearchStrategy[typing.Any]:
    if hint is bool:
        return st.booleans()
    if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
        return st.sampled_from(list(hint))
    if hint is int:  # wrapping counters: any non-negative count
        return st.integers(min_value=0, max_value=2**40)
    return st.floats(min_value=sig.minimum, max_value=sig.maximum, allow_nan=False)


@st.composite
def messages(draw: st.DrawFn, cls: type[Message]) -> Message:
    hints = typing.get_type_hints(cls)
    axis = draw(st.sampled_from(list(Axis))) if "axis" in hints else None
    dbc_msg = DB.get_message_by_frame_id(INFO[(cls, axis)].frame_id)
    values: dict[str, object] = {} if axis is None else {"axis": axis}
    for field, signal in SIGNALS[cls].items():
        values[field] = draw(_field_strategy(hints[field], dbc_msg.get_signal_by_name(signal)))
    return cls(**values)  # type: ignore[arg-type]


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip_within_half_a_step(cls: type[Message], data: st.DataObject) -> None:
    msg = data.draw(messages(cls))
    sender, receiver = Codec(), Codec()
    arb_id, frame = sender.encode(msg)
    got = receiver.decode(arb_id, frame)
    assert type(got) is cls
    dbc_msg = DB.get_message_by_frame_id(arb_id)
    for field in dataclasses.fields(cls):
        want, have = getattr(msg, field.name), getattr(got, field.name)
        if field.name == "axis":
            assert have is want
            continue
        sig = dbc_msg.get_signal_by_name(SIGNALS[cls][field.name])
        if isinstance(want, bool | enum.IntEnum):
            assert have == want
            assert type(have) is type(want)
        elif isinstance(want, int):
            assert have == want % (1 << sig.length)  # sent modulo 2^length
        else:
            assert abs(have - want) <= sig.scale / 2 * (1 + 1e-9)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fast_path_agrees_bit_for_bit_with_cantools(cls: type[Message],
                                                    data: st.DataObject) -> None:
    msg = data.draw(messages(cls))
    arb_id, frame = Codec().encode(msg)
    dbc_msg = DB.get_message_by_frame_id(arb_id)
    # cantools encodes the same physical values (plus the counter and CRC the codec chose)
    values: dict[str, object] = {"Crc": frame[0], "AliveCounter": frame[1] & 0x0F}
    for field, signal in SIGNALS[cls].items():
        value = getattr(msg, field)
        if isinstance(value, int) and not isinstance(value, bool | enum.IntEnum):
            value %= 1 << dbc_msg.get_signal_by_name(signal).length
        values[signal] = int(value) if isinstance(value, bool | enum.IntEnum) else value
    assert dbc_msg.encode(values, scaling=True, strict=True) == frame
    # ... and cantools' decode of the frame gives exactly the codec's numbers
    decoded = dbc_msg.decode(frame, decode_choices=False, scaling=True)
    got = Codec().decode(arb_id, frame)
    for field, signal in SIGNALS[cls].items():
        assert getattr(got, field) == decoded[signal], field


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=100, deadline=None)
@given(data=st.data(), scale=st.sampled_from([1.0, 3.0, -3.0]))
def test_encode_values_is_encode(cls: type[Message], data: st.DataObject, scale: float) -> None:
    """``encode_values`` (no message built) gives the bytes of ``encode``, alive counter
    included, also for values clipped at the signal limits (``scale`` pushes numbers
    out of range)."""
    msg = data.draw(messages(cls))
    hints = typing.get_type_hints(cls)
    changes = {f: getattr(msg, f) * scale for f in SIGNALS[cls]
               if hints[f] is float}
    msg = dataclasses.replace(msg, **changes)  # type: ignore[type-var]
    values = tuple(getattr(msg, f.name) for f in dataclasses.fields(cls) if f.name != "axis")
    by_message, by_values = Codec(), Codec()
    for _ in range(3):  # the alive counters advance alike
        assert by_values.encode_values(cls, getattr(msg, "axis", None), values, clip=True) \
            == by_message.encode(msg, clip=True)
    with pytest.raises(CodecError):
        by_values.encode_values(cls, getattr(msg, "axis", None), values[:-1])


@settings(max_examples=400, deadline=None)
@given(arb_id=st.one_of(st.sampled_from(sorted(m.frame_id for m in INFO.values())),
                        st.integers(min_value=0, max_value=0x1FFFFFFF)),
       frame=st.binary(min_size=0, max_size=8))
def test_arbitrary_frames_give_a_message_or_a_frame_error(arb_id: int, frame: bytes) -> None:
    codec = Codec()
    try:
        msg = codec.decode(arb_id, frame)
    except FrameError as err:
        assert err.kind in codec.rejected
        assert codec.rejected[err.kind] == 1
        assert codec.accepted == 0
        assert "\n" not in str(err)
    else:
        assert codec.accepted == 1
        # an accepted frame re-encodes to itself: no value was silently changed
        sender = Codec()
        sender._tx_counter[arb_id] = frame[1] & 0x0F
        assert sender.encode(msg) == (arb_id, frame)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=3, deadline=None)
@given(data=st.data())
def test_every_one_and_two_bit_error_is_detected(cls: type[Message], data: st.DataObject) -> None:
    # Exhaustive over the frame. CRC8-SAE-J1850 (0x1D) has Hamming distance 3 at
    # these lengths: every 1- and 2-bit error is caught, not every 3-bit one.
    arb_id, good = Codec().encode(data.draw(messages(cls)))
    n_bits = 8 * len(good)
    patterns = [(a,) for a in range(n_bits)]
    patterns += [(a, b) for a in range(n_bits) for b in range(a + 1, n_bits)]
    codec = Codec()
    for bits in patterns:
        bad = bytearray(good)
        for bit in bits:
            bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(FrameError) as info:
            codec.decode(arb_id, bytes(bad))
        assert info.value.kind in ("crc", "counter"), bits
    assert codec.accepted == 0


def _used_bits(arb_id: int) -> int:
    used = 0
    for sig in DB.get_message_by_frame_id(arb_id).signals:
        used |= ((1 << sig.length) - 1) << sig.start
    return used


@settings(max_examples=300, deadline=None)
@given(arb_id=st.sampled_from(sorted(m.frame_id for m in INFO.values())), data=st.data())
def test_any_payload_with_a_valid_crc_decodes_exactly_or_is_a_range_error(
        arb_id: int, data: st.DataObject) -> None:
    info = next(m for m in INFO.values() if m.frame_id == arb_id)
    payload = bytearray(data.draw(st.binary(min_size=info.length, max_size=info.length)))
    payload[1] = payload[1] & 0xF0 | data.draw(st.integers(0, 14))
    assert info.data_id is not None
    frame = with_crc(bytes(payload), info.data_id)
    codec = Codec()
    try:
        msg = codec.decode(arb_id, frame)
    except FrameError as err:
        assert err.kind == "range"
        return
    # the value is exactly what the bits say: re-encoding gives the same used bits
    sender = Codec()
    sender._tx_counter[arb_id] = frame[1] & 0x0F
    used = _used_bits(arb_id).to_bytes(info.length, "little")
    masked = bytes(a & b for a, b in zip(frame, used, strict=True))
    assert sender.encode(msg) == (arb_id, with_crc(masked, info.data_id))
