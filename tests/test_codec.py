"""Codec: golden frames, E2E Profile 1, every malformed-frame class, the lookup API."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from codec_reference import AUTOSAR_CRC8_VECTORS, crc8_sae_j1850, e2e_p01_crc, with_crc

from loader_rt.codec import (
    REJECT_KINDS,
    Codec,
    CounterError,
    CrcError,
    FrameCheck,
    FrameError,
    LengthError,
    RangeError,
    UnknownIdError,
    unwrap_counter,
)
from loader_rt.errors import CodecError
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
)

DBC = Path(__file__).resolve().parents[1] / "dbc" / "control_loader.dbc"

# Golden frames, each worked out by hand from the DBC layout (Intel bit order,
# bit n = bit n % 8 of byte n // 8) and the first alive counter 0. Byte 0 is
# the E2E CRC, checked separately against the reference implementation.
GOLDEN = [
    pytest.param(
        # Position 0.1 m = 10000 = 0x2710 at bits 16..31 -> bytes 2,3 = 10 27;
        # Velocity -1.2345 m/s = -12345 -> 17 bit 0x1CFC7 at bits 32..48 -> C7 CF, bit 48 = 1;
        # Force 123.45 N = 2469 = 0x9A5 at bits 49..63 -> byte 6 = (0x25 << 1) | 1 = 4B, byte 7 = 13;
        # byte 1: counter 0, Engaged (bit 12), Mode = Gradient (13), WatchdogLatched (15) -> B0.
        LoaderState(Axis.PITCH, 0.1, -1.2345, 123.45, True, CommandMode.GRADIENT, False, True),
        0x100, 0x1100, "92 B0 10 27 C7 CF 4B 13", id="LoaderState_Pitch"),
    pytest.param(
        # Force -499.99 N = -49999 -> 18 bit 0x33CB1 at bits 12..29: byte1 = 1 << 4, CB, 33.
        ForceCommand(Axis.YAW, -499.99),
        0x122, 0x1122, "75 10 CB 33", id="ForceCmd_Yaw"),
    pytest.param(
        # Gradient 1751.25 N/m = 35025 = 0x088D1 at bits 12..31 -> 10 8D 08;
        # Damping 171.04 N s/m = 8552 = 0x2168 at bits 32..48 -> 68 21, bit 48 = 0;
        # OffsetForce -12.3 N = -246 -> 15 bit 0x7F0A at bits 49..63 -> 0x0A << 1 = 14, FE.
        GradientCommand(Axis.ROLL, 1751.25, 171.04, -12.3),
        0x111, 0x1111, "27 10 8D 08 68 21 14 FE", id="GradientCmd_Roll"),
    pytest.param(
        # Centre 0.012345 m = 12345 um = 0x3039 at bits 12..31 -> 90 03 03.
        CentreCommand(Axis.PITCH, 0.012345),
        0x130, 0x1130, "BC 90 03 03", id="GradientCentre_Pitch"),
    pytest.param(
        # Request Engage = 1 at bits 12..13, Mode Gradient = 1 at bits 14..15 -> byte1 = 0x50.
        ControlCommand(Axis.PITCH, ControlRequest.ENGAGE, CommandMode.GRADIENT),
        0x300, 0x1300, "BE 50", id="Control_Pitch"),
    pytest.param(
        # Control_Yaw Disengage = 2, Legacy = 0 -> byte1 = 0x20.
        ControlCommand(Axis.YAW, ControlRequest.DISENGAGE, CommandMode.LEGACY),
        0x302, 0x1302, "E4 20", id="Control_Yaw"),
    pytest.param(
        # FrameCounter 4464 = 0x1170 at bits 12..27 -> byte1 = 0 << 4, 17, byte3 low nibble 1;
        # WakeLatency 123 us = 0x7B at bits 28..39 -> byte3 high nibble B, byte4 = 07;
        # ComputeTime 57 us = 0x39 at bits 40..51 -> 39, byte6 low nibble 0;
        # Overruns 1 at bits 52..57 -> byte6 = 10; Missed 3 at bits 58..63 -> byte7 = 0C.
        FeelTiming(4464, 123.0, 57.0, 1, 3),
        0x380, 0x1380, "42 00 17 B1 07 39 10 0C", id="FeelTiming"),
]


@pytest.fixture
def codec() -> Codec:
    return Codec()


# ----------------------------------------------------------------- reference CRC
@pytest.mark.parametrize(("hex_data", "crc"), AUTOSAR_CRC8_VECTORS, ids=lambda v: str(v))
def test_reference_crc_matches_autosar_check_values(hex_data: str, crc: int) -> None:
    assert crc8_sae_j1850(bytes.fromhex(hex_data)) == crc


def test_reference_crc_catalogue_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 check value


def test_reference_p01_matches_autosar_e2e_package_vector() -> None:
    # upstream autosar-e2e test vector: data id 0x123, 8 zero bytes, counter 0 -> CRC 0xCC
    assert e2e_p01_crc(bytes(8), 0x123) == 0xCC


# ----------------------------------------------------------------- golden frames
@pytest.mark.parametrize(("msg", "arb_id", "data_id", "hex_frame"), GOLDEN)
def test_golden_encode(codec: Codec, msg: object, arb_id: int, data_id: int,
                       hex_frame: str) -> None:
    frame = bytes.fromhex(hex_frame)
    assert codec.encode(msg) == (arb_id, frame)  # type: ignore[arg-type]


@pytest.mark.parametrize(("msg", "arb_id", "data_id", "hex_frame"), GOLDEN)
def test_golden_decode(codec: Codec, msg: object, arb_id: int, data_id: int,
                       hex_frame: str) -> None:
    got = codec.decode(arb_id, bytes.fromhex(hex_frame))
    assert type(got) is type(msg)
    # raw * scale is not always the decimal literal (-12345 * 1e-4 = -1.2345000000000002)
    assert dataclasses.astuple(got) == pytest.approx(dataclasses.astuple(msg), rel=0, abs=1e-12)
    for a, b in zip(dataclasses.astuple(got), dataclasses.astuple(msg), strict=True):
        assert type(a) is type(b)
    assert codec.accepted == 1


@pytest.mark.parametrize(("msg", "arb_id", "data_id", "hex_frame"), GOLDEN)
def test_golden_crc_is_p01_over_data_id_and_payload(codec: Codec, msg: object, arb_id: int,
                                                    data_id: int, hex_frame: str) -> None:
    frame = bytes.fromhex(hex_frame)
    assert frame[0] == e2e_p01_crc(frame, data_id)
    info = {m.frame_id: m for m in codec.messages()}[arb_id]
    assert info.data_id == data_id
    # a different data id (masquerading frame) gives a different CRC
    assert frame[0] != e2e_p01_crc(frame, data_id ^ 0x0001)


def test_feel_timing_counters_are_sent_modulo_their_width(codec: Codec) -> None:
    _, data = codec.encode(FeelTiming(4464 + 65536, 123.0, 57.0, 1 + 64, 3 + 128))
    assert data == bytes.fromhex("42 00 17 B1 07 39 10 0C")


def test_alive_counter_runs_0_to_14_per_frame_id(codec: Codec) -> None:
    pitch = ForceCommand(Axis.PITCH, 1.0)
    counters = [codec.encode(pitch)[1][1] & 0x0F for _ in range(17)]
    assert counters == [*range(15), 0, 1]
    # another frame id has its own counter; another codec (another sender) too
    assert codec.encode(ForceCommand(Axis.ROLL, 1.0))[1][1] & 0x0F == 0
    assert Codec().encode(pitch)[1][1] & 0x0F == 0


def test_sender_and_receiver_codecs_stream(codec: Codec) -> None:
    receiver = Codec()
    for i in range(40):
        msg = GradientCommand(Axis.YAW, 100.0 * i, 2.0 * i, -0.5 * i)
        got = receiver.decode(*codec.encode(msg))
        assert got == msg
    assert receiver.accepted == 40
    assert receiver.counter_jumps == 0
    assert sum(receiver.rejected.values()) == 0


# ----------------------------------------------------------------- malformed frames
def _rejected(kind: str) -> dict[str, int]:
    expected = dict.fromkeys(REJECT_KINDS, 0)
    expected[kind] = 1
    return expected


def _good(codec: Codec) -> tuple[int, bytes]:
    return Codec().encode(
        LoaderState(Axis.ROLL, -0.2, 0.5, -42.0, True, CommandMode.LEGACY, False, False))


@pytest.mark.parametrize("arb_id", [0x000, 0x103, 0x7FF, 0x1FFFFFFF], ids=hex)
def test_unknown_id_rejected_and_counted(codec: Codec, arb_id: int) -> None:
    with pytest.raises(UnknownIdError) as info:
        codec.decode(arb_id, bytes(8))
    assert info.value.kind == "unknown_id"
    assert f"0x{arb_id:x}" in str(info.value)
    assert codec.rejected == _rejected("unknown_id")


def test_extended_id_is_unknown_even_if_the_number_matches(codec: Codec) -> None:
    arb_id, data = _good(codec)
    with pytest.raises(UnknownIdError):
        codec.decode(arb_id, data, is_extended_id=True)


@pytest.mark.parametrize("cut", [-1, +1, -6, -8], ids=["short1", "long1", "short6", "empty"])
def test_wrong_length_rejected_and_counted(codec: Codec, cut: int) -> None:
    arb_id, data = _good(codec)
    bad = data[:cut] if cut < 0 else data + bytes(cut)
    with pytest.raises(LengthError, match="LoaderState_Roll") as info:
        codec.decode(arb_id, bad)
    assert info.value.kind == "length"
    assert codec.rejected == _rejected("length")


@pytest.mark.parametrize("bit", [0, 7, 12, 15, 16, 40, 63])
def test_flipped_bit_fails_the_crc(codec: Codec, bit: int) -> None:
    arb_id, data = _good(codec)
    bad = bytearray(data)
    bad[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(CrcError, match="CRC") as info:
        codec.decode(arb_id, bytes(bad))
    assert info.value.kind == "crc"
    assert codec.rejected == _rejected("crc")
    assert codec.accepted == 0


def test_frame_sent_under_another_id_fails_the_crc(codec: Codec) -> None:
    # same layout, different data id: masquerading is caught by the CRC
    _, data = _good(codec)
    with pytest.raises(CrcError):
        codec.decode(codec.frame_id(LoaderState, Axis.PITCH), data)


def test_repeated_counter_is_a_stale_frame(codec: Codec) -> None:
    arb_id, data = _good(codec)
    codec.decode(arb_id, data)
    with pytest.raises(CounterError, match="repeated") as info:
        codec.decode(arb_id, data)
    assert info.value.kind == "counter"
    assert codec.rejected == _rejected("counter")
    assert codec.accepted == 1
    codec.reset_counters()
    codec.decode(arb_id, data)  # history forgotten: accepted again
    assert codec.accepted == 2


def test_counter_jump_is_accepted_and_counted(codec: Codec) -> None:
    sender = Codec()
    frames = [sender.encode(ForceCommand(Axis.PITCH, float(i))) for i in range(20)]
    for i in (0, 1, 4, 5, 19):  # lose 2, then 13 (counter 5 -> 4 wraps through 14)
        assert codec.decode(*frames[i]) == ForceCommand(Axis.PITCH, float(i))
    assert codec.counter_jumps == 2 + 13
    assert codec.accepted == 5
    assert sum(codec.rejected.values()) == 0


def test_counter_15_is_invalid_in_profile_1(codec: Codec) -> None:
    arb_id, data = _good(codec)
    frame = bytearray(data)
    frame[1] |= 0x0F
    with pytest.raises(CounterError, match="15"):
        codec.decode(arb_id, with_crc(bytes(frame), 0x1101))
    assert codec.rejected == _rejected("counter")


@pytest.mark.parametrize(("arb_id", "data_id", "hex_frame", "field"), [
    # Position raw 32001 (0x7D01) > 32000 = 0.32 m
    (0x101, 0x1101, "00 00 01 7D 00 00 00 00", "position_m"),
    # Position raw -32768 (0x8000) < -32000
    (0x101, 0x1101, "00 00 00 80 00 00 00 00", "position_m"),
    # Velocity raw 65001 (0x0FDE9) > 65000 = 6.5 m/s
    (0x101, 0x1101, "00 00 00 00 E9 FD 00 00", "velocity_m_per_s"),
    # Force raw -16384 (15 bit 0x4000 at bit 49 -> byte 7 = 0x80) < -16000
    (0x101, 0x1101, "00 00 00 00 00 00 00 80", "force_n"),
    # Damping raw 0x1FFFF > 125000 = 2500 N s/m
    (0x110, 0x1110, "00 00 00 00 FF FF 01 00", "damping_n_s_per_m"),
    # Control Mode raw 3 (no CommandMode 3)
    (0x301, 0x1301, "00 C0", "mode"),
])
def test_out_of_range_raw_with_valid_crc_rejected(codec: Codec, arb_id: int, data_id: int,
                                                  hex_frame: str, field: str) -> None:
    frame = with_crc(bytes.fromhex(hex_frame), data_id)
    with pytest.raises(RangeError, match=field) as info:
        codec.decode(arb_id, frame)
    assert info.value.kind == "range"
    assert codec.rejected == _rejected("range")
    assert codec.inspect(arb_id, frame).crc_ok is True


def test_range_error_does_not_count_as_lost_frame(codec: Codec) -> None:
    good = bytes.fromhex("00 01 00 00 00 00 00 00")  # counter 1, all zero
    bad = bytes.fromhex("00 02 01 7D 00 00 00 00")  # counter 2, position out of range
    after = bytes.fromhex("00 03 00 00 00 00 00 00")  # counter 3
    codec.decode(0x101, with_crc(good, 0x1101))
    with pytest.raises(RangeError):
        codec.decode(0x101, with_crc(bad, 0x1101))
    codec.decode(0x101, with_crc(after, 0x1101))
    assert codec.counter_jumps == 0
    assert codec.accepted == 2


def test_every_frame_error_is_a_codec_error_with_its_kind() -> None:
    kinds = {cls.kind for cls in (UnknownIdError, LengthError, CrcError, CounterError, RangeError)}
    # the FrameError kinds plus the E2E P01 receiver's verdicts of Codec.receive
    assert kinds | {"repeated", "sequence", "conflict"} == set(REJECT_KINDS)
    for cls in (UnknownIdError, LengthError, CrcError, CounterError, RangeError):
        assert issubclass(cls, FrameError)
        assert issubclass(cls, CodecError)


# ----------------------------------------------------------------- encode limits
def test_encode_out_of_range_raises_unless_clip(codec: Codec) -> None:
    msg = GradientCommand(Axis.PITCH, 30_000.0, 10.0, 0.0)
    with pytest.raises(RangeError, match=r"gradient_n_per_m.*0\.\.25000 N/m"):
        codec.encode(msg)
    arb_id, data = codec.encode(msg, clip=True)
    assert Codec().decode(arb_id, data).gradient_n_per_m == pytest.approx(25_000.0)  # type: ignore[union-attr]


@pytest.mark.parametrize("value", [math.inf, -math.inf], ids=["inf", "-inf"])
def test_encode_infinite_clips_only_when_asked(codec: Codec, value: float) -> None:
    with pytest.raises(RangeError, match="finite"):
        codec.encode(ForceCommand(Axis.PITCH, value))
    got = Codec().decode(*codec.encode(ForceCommand(Axis.PITCH, value), clip=True))
    assert got == ForceCommand(Axis.PITCH, math.copysign(800.0, value))


def test_encode_nan_never_encodes(codec: Codec) -> None:
    for clip in (False, True):
        with pytest.raises(RangeError, match="finite"):
            codec.encode(CentreCommand(Axis.YAW, math.nan), clip=clip)


def test_negative_damping_and_counters_are_out_of_range(codec: Codec) -> None:
    with pytest.raises(RangeError, match="damping"):
        codec.encode(GradientCommand(Axis.PITCH, 1000.0, -1.0, 0.0))
    with pytest.raises(RangeError, match="overruns"):
        codec.encode(FeelTiming(1, 1.0, 1.0, -1, 0))


def test_value_within_half_a_step_of_a_limit_rounds_onto_it(codec: Codec) -> None:
    got = Codec().decode(*codec.encode(CentreCommand(Axis.PITCH, 0.32 + 0.4e-6)))
    assert got == CentreCommand(Axis.PITCH, 0.32)
    with pytest.raises(RangeError):
        codec.encode(CentreCommand(Axis.PITCH, 0.32 + 0.6e-6))


# ----------------------------------------------------------------- lookups and inspect
def test_lookup_api(codec: Codec) -> None:
    assert codec.frame_id(LoaderState, Axis.PITCH) == 0x100
    assert codec.frame_id(GradientCommand, Axis.YAW) == 0x112
    assert codec.frame_id(FeelTiming) == 0x380
    assert codec.message_name(0x131) == "GradientCentre_Roll"
    assert codec.cycle_time_s(0x100) == pytest.approx(0.001)
    assert codec.cycle_time_s(0x130) == pytest.approx(0.010)
    with pytest.raises(UnknownIdError):
        codec.message_name(0x7FF)
    with pytest.raises(CodecError, match="FeelTiming axis pitch"):
        codec.frame_id(FeelTiming, Axis.PITCH)
    assert sum(codec.rejected.values()) == 0  # lookups are not frames


def test_messages_cover_every_kind_and_axis(codec: Codec) -> None:
    infos = codec.messages()
    assert [m.frame_id for m in infos] == sorted(m.frame_id for m in infos)
    per_axis = {LoaderState, ForceCommand, GradientCommand, CentreCommand, ControlCommand}
    keys = {(m.message_type, m.axis) for m in infos}
    assert keys == {(t, a) for t in per_axis for a in Axis} | {(FeelTiming, None),
                                                                        (FeelConfig, None)}
    assert all(m.has_e2e for m in infos)
    assert len({m.data_id for m in infos}) == len(infos)
    senders = {m.message_type: m.sender for m in infos}
    assert senders[LoaderState] == "Loader"
    assert {senders[t] for t in per_axis - {LoaderState} | {FeelTiming}} == {"FeelComputer"}


def test_inspect_is_stateless_and_never_raises_on_a_known_id(codec: Codec) -> None:
    arb_id, data = _good(codec)
    for _ in range(2):  # no counter history: the repeat is not a problem here
        assert codec.inspect(arb_id, data) == FrameCheck(
            name="LoaderState_Roll", frame_id=arb_id, counter=0, crc_ok=True, length_ok=True)
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    assert codec.inspect(arb_id, bad).crc_ok is False
    short = codec.inspect(arb_id, data[:1])
    assert (short.length_ok, short.crc_ok, short.counter) == (False, None, None)
    assert codec.inspect(arb_id, data[:5]).length_ok is False
    assert codec.accepted == 0
    assert sum(codec.rejected.values()) == 0
    with pytest.raises(UnknownIdError):
        codec.inspect(0x7FF, data)


def test_dbc_path_argument_loads_the_same_contract() -> None:
    assert Codec(dbc_path=DBC).messages() == Codec().messages()


def test_wrapping_counters_and_unwrap(codec: Codec) -> None:
    assert codec.counter_modulus(FeelTiming, "frame_counter") == 1 << 16
    assert codec.counter_modulus(FeelTiming, "overruns") == 64
    assert codec.counter_modulus(FeelTiming, "missed") == 64
    assert codec.counter_modulus(FeelTiming, "compute_us") is None
    assert codec.counter_modulus(LoaderState, "position_m") is None
    with pytest.raises(CodecError, match="no field"):
        codec.counter_modulus(FeelTiming, "nonsense")
    # a monitor unwrapping FeelTiming frames recovers the sender's cumulative counts
    receiver, frames_total, overruns_total = Codec(), 0, 0
    for frame_counter, overruns in [(10, 0), (65_530, 63), (65_541, 64), (130_000, 126)]:
        got = receiver.decode(*codec.encode(FeelTiming(frame_counter, 1.0, 1.0, overruns, 0)))
        assert isinstance(got, FeelTiming)
        frames_total = unwrap_counter(frames_total, got.frame_counter, 1 << 16)
        overruns_total = unwrap_counter(overruns_total, got.overruns, 64)
        assert (frames_total, overruns_total) == (frame_counter, overruns)
    assert unwrap_counter(5, 5, 64) == 5  # no change is no change, not a full wrap
