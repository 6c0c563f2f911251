"""FlightGear's FDM packet (loader_rt.flight.fgnet), v24 and v25, against the
ctypes transcription of the C header (tests/fg_reference.py): every offset and
size, values packed by ctypes and read by us and the other way round, each
datagram decoded by the layout its version names, and the rejection of short,
oversize, unknown-version and non-finite datagrams."""

from __future__ import annotations

import ctypes
import math
import struct

import pytest
from fg_reference import FGNetFDM, FGNetFDM25
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.flight import fgnet
from loader_rt.flight.fgnet import FdmSample, Reject, build_fdm, decode_fdm, packet_version

G_FT = 9.80665 / 0.3048


@pytest.mark.parametrize(("layout", "ref", "size"), [
    (fgnet.FDM_V24_LAYOUT, FGNetFDM, 408), (fgnet.FDM_V25_LAYOUT, FGNetFDM25, 552),
], ids=["fdm-v24", "fdm-v25"])
def test_layout_matches_the_c_header(layout, ref, size: int) -> None:
    assert ctypes.sizeof(ref) == size
    assert fgnet.make_struct(layout).sizeof() == size
    ours = fgnet.offsets(layout)
    for name, *_ in ref._fields_:
        assert ours[name] == getattr(ref, name).offset, name
    assert set(ours) == {n for n, *_ in ref._fields_}


def _fdm(version: int = 24, **values) -> bytes:
    p = FGNetFDM() if version == 24 else FGNetFDM25()
    p.version = version
    for k, v in values.items():
        if isinstance(v, list):
            getattr(p, k)[:] = v
        else:
            setattr(p, k, v)
    return bytes(p)


def test_decodes_a_packet_packed_by_ctypes() -> None:
    data = _fdm(A_Z_pilot=-2.5 * G_FT, vcas=300.0, altitude=3048.0, elevator=-0.25,
                elevator_trim_tab=-0.125, num_wheels=3, wow=[0, 1, 0],
                cur_time=fgnet.JSBSIM_CUR_TIME)
    s = decode_fdm(data)
    assert isinstance(s, FdmSample)
    assert s.n_z_g == pytest.approx(2.5, rel=1e-6)
    assert s.calibrated_airspeed_m_per_s == pytest.approx(300 * 1852 / 3600, rel=1e-6)
    assert (s.altitude_m, s.elevator_norm, s.pitch_trim_norm, s.on_ground) == (
        3048.0, -0.25, -0.125, True)


def test_the_trim_tab_is_the_trim_only_in_jsbsims_packets() -> None:
    """JSBSim's FLIGHTGEAR output writes its pitch trim command into elevator_trim_tab
    and a fixed cur_time; FlightGear writes the time and a surface position no FDM
    sets: its trim is unknown (NaN), not 0."""
    fg = decode_fdm(_fdm(elevator_trim_tab=0.0, cur_time=1_766_000_000))
    assert isinstance(fg, FdmSample) and math.isnan(fg.pitch_trim_norm)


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


@pytest.mark.parametrize("version", [24, 25])
def test_each_version_is_read_by_its_own_layout(version: int) -> None:
    data = _fdm(version, A_Z_pilot=-1.5 * G_FT, vcas=350.0, altitude=1000.0,
                elevator_trim_tab=0.0625, num_wheels=3, wow=[0, 0, 1],
                cur_time=fgnet.JSBSIM_CUR_TIME)
    assert len(data) == {24: 408, 25: 552}[version] and packet_version(data) == version
    s = decode_fdm(data)
    assert isinstance(s, FdmSample) and s.version == version
    assert (s.n_z_g, s.altitude_m, s.pitch_trim_norm, s.on_ground) == (
        pytest.approx(1.5, rel=1e-6), 1000.0, 0.0625, True)
    assert s.calibrated_airspeed_m_per_s == pytest.approx(350 * 1852 / 3600, rel=1e-6)
    ref = (FGNetFDM if version == 24 else FGNetFDM25).from_buffer_copy(
        build_fdm(version, vcas=123.0, wow=[1, 0, 0]))
    assert (ref.version, ref.vcas, list(ref.wow)) == (version, 123.0, [1, 0, 0])


GOOD = _fdm(vcas=300.0, A_Z_pilot=-G_FT)


@pytest.mark.parametrize(("data", "reason"), [
    (b"", Reject.SHORT),
    (b"\x00\x00", Reject.SHORT),
    (GOOD[:200], Reject.SHORT),
    (GOOD + b"\x00", Reject.OVERSIZE),
    (GOOD * 2, Reject.OVERSIZE),
    (struct.pack(">I", 25) + GOOD[4:], Reject.SHORT),  # v25 is longer than v24
    (_fdm(25, vcas=1.0)[:408], Reject.SHORT),
    (struct.pack(">I", 24) + _fdm(25)[4:], Reject.OVERSIZE),
    (struct.pack(">I", 26) + GOOD[4:], Reject.VERSION),
    (struct.pack(">I", 27) + bytes(740), Reject.VERSION),  # a native controls packet
    (_fdm(vcas=math.nan), Reject.NONFINITE),
    (_fdm(A_Z_pilot=math.inf), Reject.NONFINITE),
    (_fdm(altitude=-math.inf), Reject.NONFINITE),
    (_fdm(rpm=[0.0, 0.0, math.nan, 0.0]), Reject.NONFINITE),
], ids=["empty", "2-bytes", "truncated", "one-extra", "double", "v25-word-v24-body",
          "v25-truncated", "v24-word-v25-body", "v26", "ctrls",
        "nan-vcas", "inf-az", "inf-alt", "nan-array"])
def test_bad_datagrams_are_rejected_with_a_reason(data: bytes, reason: Reject) -> None:
    assert decode_fdm(data) is reason


@given(st.binary(max_size=1000))
def test_any_bytes_decode_or_reject_never_raise(data: bytes) -> None:
    assert isinstance(decode_fdm(data), FdmSample | Reject)
