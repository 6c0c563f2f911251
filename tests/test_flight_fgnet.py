"""FlightGear native packets (loader_rt.flight.fgnet) against the ctypes
transcription of the C headers (tests/fg_reference.py): every offset and size,
values packed by ctypes and read by us and the other way round, and the
rejection of short, oversize, wrong-version and non-finite datagrams."""

from __future__ import annotations

import ctypes
import math
import struct

import pytest
from fg_reference import FGNetCtrls, FGNetFDM
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.flight import fgnet
from loader_rt.flight.fgnet import CtrlsBuilder, FdmSample, Reject, build_fdm, decode_fdm

G_FT = 9.80665 / 0.3048


@pytest.mark.parametrize(("layout", "ref", "size"), [
    (fgnet.FDM_V24_LAYOUT, FGNetFDM, 408), (fgnet.CTRLS_V27_LAYOUT, FGNetCtrls, 744),
], ids=["fdm-v24", "ctrls-v27"])
def test_layout_matches_the_c_header(layout, ref, size: int) -> None:
    assert ctypes.sizeof(ref) == size
    assert fgnet.make_struct(layout).sizeof() == size
    ours = fgnet.offsets(layout)
    for name, *_ in ref._fields_:
        assert ours[name] == getattr(ref, name).offset, name
    assert set(ours) - {n for n, *_ in ref._fields_} <= {"_pad0", "_pad1", "_pad2"}


def _fdm(**values) -> bytes:
    p = FGNetFDM()
    p.version = 24
    for k, v in values.items():
        if isinstance(v, list):
            getattr(p, k)[:] = v
        else:
            setattr(p, k, v)
    return bytes(p)


def test_decodes_a_packet_packed_by_ctypes() -> None:
    data = _fdm(A_Z_pilot=-2.5 * G_FT, vcas=300.0, altitude=3048.0, elevator=-0.25,
                elevator_trim_tab=-0.125, num_wheels=3, wow=[0, 1, 0])
    s = decode_fdm(data)
    assert isinstance(s, FdmSample)
    assert s.n_z_g == pytest.approx(2.5, rel=1e-6)
    assert s.calibrated_airspeed_m_per_s == pytest.approx(300 * 1852 / 3600, rel=1e-6)
    assert (s.altitude_m, s.elevator_norm, s.pitch_trim_norm, s.on_ground) == (
        3048.0, -0.25, -0.125, True)


def test_wheels_beyond_num_wheels_are_ignored() -> None:
    s = decode_fdm(_fdm(num_wheels=1, wow=[0, 1, 1]))
    assert isinstance(s, FdmSample) and not s.on_ground


def test_our_builder_is_read_back_by_ctypes() -> None:
    data = build_fdm(vcas=250.0, A_Z_pilot=-G_FT, rpm=[1.0, 2.0, 3.0, 4.0])
    ref = FGNetFDM.from_buffer_copy(data)
    assert (ref.version, ref.vcas, ref.A_Z_pilot, list(ref.rpm)) == (
        24, 250.0, pytest.approx(-G_FT), [1.0, 2.0, 3.0, 4.0])
    with pytest.raises(KeyError):
        build_fdm(no_such_field=1.0)


@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_controls_packets_read_by_ctypes(ail: float, elev: float, rud: float, trim: float) -> None:
    data = CtrlsBuilder().build(aileron=ail, elevator=elev, rudder=rud, elevator_trim=trim)
    assert len(data) == ctypes.sizeof(FGNetCtrls)
    c = FGNetCtrls.from_buffer_copy(data)
    assert (c.version, c.aileron, c.elevator, c.rudder, c.elevator_trim) == (
        27, ail, elev, rud, trim)
    assert (c.flaps, c.throttle[0], c.freeze) == (0.0, 0.0, 0)
    # and construct's own parse of the whole packet agrees
    assert fgnet.decode_ctrls(data).elevator == elev


def test_a_builder_reused_carries_no_stale_values() -> None:
    b = CtrlsBuilder()
    b.build(elevator=0.5, rudder=0.3)
    c = FGNetCtrls.from_buffer_copy(b.build(elevator=-0.1))
    assert (c.elevator, c.rudder) == (-0.1, 0.0)


GOOD = _fdm(vcas=300.0, A_Z_pilot=-G_FT)


@pytest.mark.parametrize(("data", "reason"), [
    (b"", Reject.SHORT),
    (b"\x00\x00", Reject.SHORT),
    (GOOD[:200], Reject.SHORT),
    (GOOD + b"\x00", Reject.OVERSIZE),
    (GOOD * 2, Reject.OVERSIZE),
    (struct.pack(">I", 25) + GOOD[4:], Reject.VERSION),
    (struct.pack(">I", 27) + bytes(740), Reject.VERSION),  # a controls packet on the FDM port
    (_fdm(vcas=math.nan), Reject.NONFINITE),
    (_fdm(A_Z_pilot=math.inf), Reject.NONFINITE),
    (_fdm(altitude=-math.inf), Reject.NONFINITE),
    (_fdm(rpm=[0.0, 0.0, math.nan, 0.0]), Reject.NONFINITE),
], ids=["empty", "2-bytes", "truncated", "one-extra", "double", "v25", "ctrls",
        "nan-vcas", "inf-az", "inf-alt", "nan-array"])
def test_bad_datagrams_are_rejected_with_a_reason(data: bytes, reason: Reject) -> None:
    assert decode_fdm(data) is reason


@given(st.binary(max_size=1000))
def test_any_bytes_decode_or_reject_never_raise(data: bytes) -> None:
    assert isinstance(decode_fdm(data), FdmSample | Reject)
