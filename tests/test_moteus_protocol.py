"""The moteus register protocol against the upstream ``moteus`` library (the other end):
our command frames are the library's ``make_position`` frames byte for byte and parse
with ``moteus.protocol.parse_registers``; replies written with ``moteus.protocol.Writer``
parse with ours; the ids are the library's; golden frames from the reference's A.3
example; CAN FD lengths and timing; the project's DBC still refuses FD frames."""

from __future__ import annotations

import io
import math

import moteus
import moteus.multiplex as mp
import moteus.transport
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from loader_rt.codec import Codec, UnknownIdError
from loader_rt.fd import FD_LENGTHS, fd_frame_time, fd_length
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.moteus import protocol as p

R = moteus.Register
_finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
_unit = st.floats(0.0, 1.0, allow_nan=False, width=32)


@settings(max_examples=40)
@given(pos=_finite, ff=_finite, kp=_unit, kd=_unit, torque=st.floats(0, 100, width=32),
       wd=st.floats(0.0625, 10, width=32), dev=st.integers(1, 126), src=st.integers(0, 127),
       prefix=st.integers(0, 0x1FFF))
@example(pos=0.0, ff=0.0, kp=0.0, kd=0.0, torque=0.0, wd=0.1, dev=1, src=0, prefix=0)
def test_position_frame_is_the_librarys_make_position(
        pos: float, ff: float, kp: float, kd: float, torque: float, wd: float, dev: int,
        src: int, prefix: int) -> None:
    ctl = moteus.Controller(id=dev, source_can_id=src, can_prefix=prefix)
    up = ctl.make_position(position=pos, velocity=0.0, feedforward_torque=ff, kp_scale=kp,
                           kd_scale=kd, maximum_torque=torque, watchdog_timeout=wd, query=True)
    ours = p.position_frame(p.PositionCommand(pos, 0.0, ff, kp, kd, torque, wd))
    assert ours[:len(up.data)] == up.data  # (the transport pads with 0x50, as we do)
    assert set(ours[len(up.data):]) <= {p.PAD} and len(ours) in FD_LENGTHS
    frame = moteus.transport.Transport([])._command_to_frame(up)
    assert p.arbitration_id(src, dev, prefix=prefix) == frame.arbitration_id
    assert frame.is_extended_id and frame.is_fd and frame.bitrate_switch
    parsed = moteus.protocol.parse_registers(ours)
    assert parsed.command[R.MODE] == int(moteus.Mode.POSITION)
    for reg, value in ((R.COMMAND_POSITION, pos), (R.COMMAND_VELOCITY, 0.0),
                       (R.COMMAND_FEEDFORWARD_TORQUE, ff), (R.COMMAND_KP_SCALE, kp),
                       (R.COMMAND_KD_SCALE, kd), (R.COMMAND_POSITION_MAX_TORQUE, torque),
                       (R.COMMAND_TIMEOUT, wd)):
        assert parsed.command[reg] == pytest.approx(value, rel=1e-6, abs=1e-9)
    assert parsed.query == [(int(r), int(res)) for r, res in p.QUERY]
    assert p.parse(ours).writes == parsed.command


def test_compact_frame_is_the_librarys_at_those_resolutions() -> None:
    pr = moteus.PositionResolution()
    pr.position = pr.feedforward_torque = mp.INT32
    pr.kp_scale = pr.kd_scale = pr.maximum_torque = pr.watchdog_timeout = mp.INT16
    qr = moteus.QueryResolution()
    qr.mode = qr.position = qr.velocity = qr.torque = mp.INT32
    ctl = moteus.Controller(id=1, position_resolution=pr, query_resolution=qr)
    up = ctl.make_position(position=0.1, feedforward_torque=-0.3, kp_scale=0.5, kd_scale=0.25,
                           maximum_torque=3.9, watchdog_timeout=0.1, query=True)
    ours = p.position_frame(p.PositionCommand(0.1, 0.0, -0.3, 0.5, 0.25, 3.9, 0.1), compact=True)
    assert ours == up.data and len(ours) == 32
    got = moteus.protocol.parse_registers(ours).command
    assert got[R.COMMAND_POSITION] == pytest.approx(0.1, abs=1e-5)
    assert got[R.COMMAND_KP_SCALE] == pytest.approx(0.5, abs=1 / 32767)
    assert R.COMMAND_VELOCITY not in got  # its default, 0
    with pytest.raises(ValueError, match="no velocity"):
        p.position_frame(p.PositionCommand(0.1, 1.0, 0, 0, 0, 0, 0.1), compact=True)


def test_stop_and_query_frames_are_the_librarys() -> None:
    ctl = moteus.Controller(id=1)
    assert p.stop_frame().startswith(ctl.make_stop(query=True).data)
    assert p.query_frame().startswith(ctl.make_query().data)
    assert moteus.protocol.parse_registers(p.query_frame()).command == {}


def _writer_reply(values: list[tuple[int, int, float]]) -> bytes:
    """A reply in the documented layout, written with the library's Writer."""
    buf = io.BytesIO()
    w = moteus.protocol.Writer(buf)
    for reg, res, value in values:
        w.write_int8(0x20 | res << 2 | 1)
        w.write_varuint(reg)
        if reg == R.POSITION:
            w.write_position(value, res)
        elif reg == R.VELOCITY:
            w.write_velocity(value, res)
        elif reg == R.TORQUE:
            w.write_torque(value, res)
        elif reg == R.VOLTAGE:
            w.write_voltage(value, res)
        elif reg == R.TEMPERATURE:
            w.write_temperature(value, res)
        else:
            w.write_int(value, res)
    return buf.getvalue()


@settings(max_examples=40)
@given(pos=st.floats(-3, 3), vel=st.floats(-8, 8), torque=st.floats(-30, 30),
       res=st.sampled_from([mp.INT16, mp.INT32, mp.F32]), mode=st.sampled_from([0, 1, 10, 11]),
       fault=st.integers(0, 40))
def test_replies_written_by_the_library_parse(pos: float, vel: float, torque: float,
                                              res: int, mode: int, fault: int) -> None:
    data = _writer_reply([(R.MODE, mp.INT8, mode), (R.POSITION, res, pos),
                          (R.VELOCITY, res, vel), (R.TORQUE, res, torque),
                          (R.VOLTAGE, mp.INT8, 24.0), (R.TEMPERATURE, mp.INT8, 31.0),
                          (R.FAULT, mp.INT8, fault)])
    got = p.status(p.parse(p.padded(data)))
    lsb = {mp.INT16: (1e-4, 2.5e-4, 0.01), mp.INT32: (1e-5, 1e-5, 1e-3),
           mp.F32: (1e-6, 1e-6, 1e-6)}[res]
    assert got.mode == mode and got.fault == fault
    assert got.position_rev == pytest.approx(pos, abs=lsb[0] * 1.01 + 1e-6 * abs(pos))
    assert got.velocity_rev_per_s == pytest.approx(vel, abs=lsb[1] * 1.01 + 1e-6 * abs(vel))
    assert got.torque_nm == pytest.approx(torque, abs=lsb[2] * 1.01 + 1e-6 * abs(torque))
    assert (got.voltage_v, got.temperature_c) == (24.0, 31.0)
    # and our own reply (the emulated controller's) parses with the library
    ours = p.reply_frame([(r, res_, v) for (r, res_), v in zip(
        p.QUERY, (mode, pos, vel, torque, 24.0, 31.0, fault), strict=True)])
    back = moteus.protocol.parse_registers(ours).response
    assert back[R.MODE] == mode and back[R.FAULT] == fault
    assert back[R.POSITION] == pytest.approx(pos, rel=1e-6, abs=1e-9)


def test_golden_frames_of_the_reference_example() -> None:
    """docs/reference.md, A.3: a command with int16 registers and its reply."""
    cmd = p.parse(bytes.fromhex("01000a07206000200150ff140400130d"))
    assert cmd.writes[p.Reg.MODE] == 10
    assert cmd.writes[p.Reg.COMMAND_POSITION] == pytest.approx(96 * 1e-4)
    assert cmd.writes[p.Reg.COMMAND_VELOCITY] == pytest.approx(288 * 2.5e-4)
    assert cmd.writes[p.Reg.COMMAND_FEEDFORWARD_TORQUE] == pytest.approx(-1.76)
    assert [r for r, _ in cmd.reads] == [0, 1, 2, 3, 0x0D, 0x0E, 0x0F]
    got = p.status(p.parse(bytes.fromhex("2404000a005000000170ff230d181400")))
    assert got == p.Status(10, pytest.approx(0.008), pytest.approx(0.064),  # type: ignore[arg-type]
                           pytest.approx(-1.44), 12.0, 20.0, 0)
    assert p.split_id(0x100) == p.Address(0, False, 1, 0)  # "from device 1 to device 0"
    assert p.split_id(0x8001) == p.Address(0, True, 0, 1)


def test_integer_registers_saturate_and_carry_nan_as_the_library_does() -> None:
    for value in (1e9, -1e9, math.nan, 0.123456):
        for res in (p.Res.INT8, p.Res.INT16, p.Res.INT32):
            raw = p.to_raw(p.Reg.COMMAND_POSITION, res, value)
            up = mp.saturate(value, int(res), p._SCALE[p.Reg.COMMAND_POSITION][res])
            assert raw == up
    assert math.isnan(p.from_raw(p.Reg.POSITION, p.Res.INT16, -32768))


@pytest.mark.parametrize("bad", [b"\x01", b"\x0d\x20\x00\x00", b"\x60\x00", b"\x14\x04"],
                         ids=["no-register", "short-value", "unknown-subframe", "no-start"])
def test_malformed_frames_are_refused(bad: bytes) -> None:
    with pytest.raises(ValueError):
        p.parse(bad)
    with pytest.raises(ValueError, match="reply without"):
        p.status(p.parse(p.reply_frame([(p.Reg.MODE, p.Res.INT8, 10)])))


def test_fd_lengths_and_frame_time() -> None:
    assert [fd_length(n) for n in (0, 8, 9, 13, 21, 33, 49, 64)] == [0, 8, 12, 16, 24, 48, 64, 64]
    with pytest.raises(ValueError):
        fd_length(65)
    # by hand: 64 bytes, extended id, 1/5 Mbit/s: 36 arbitration + 13 tail nominal bits;
    # 1 + 4 + 512 + 4 + 21 + 7 = 549 data-phase bits at a fifth of the time; dynamic
    # stuffing at worst (36 + 5 + 512 - 1) // 4 = 138, split by the phases' lengths
    t = fd_frame_time(64, extended=True, bitrate_switch=True, nominal_bitrate=1_000_000,
                      data_bitrate=5_000_000)
    assert t.unstuffed == pytest.approx(49 + 549 / 5)
    share = 549 / (36 + 549)
    assert t.stuffed == pytest.approx(t.unstuffed + 138 * (1 - share) + 138 * share / 5)
    # no bit-rate switch, standard id, 8 bytes: 17 + 13 + (1 + 4 + 64 + 4 + 17 + 6)
    assert fd_frame_time(8).unstuffed == 17 + 13 + 96


def test_the_project_dbc_stays_classic_and_refuses_fd_frames_on_its_ids() -> None:
    codec = Codec()
    arb_id, data = codec.encode(LoaderState(Axis.PITCH, 0.01, 0.0, 5.0, True,
                                            CommandMode.GRADIENT, False, False))
    assert codec.decode(arb_id, data).position_m == pytest.approx(0.01, abs=1e-4)  # classic
    with pytest.raises(UnknownIdError, match="CAN FD"):
        codec.decode(arb_id, data, is_fd=True)
    assert codec.receive(arb_id, data, is_fd=True).kind == UnknownIdError.kind
    assert codec.rejected[UnknownIdError.kind] == 2
