"""FlightGear's native FDM packet, written as data (FGNetFDM v24 and v25).

The layouts are FlightGear's C struct, transcribed field by field from
``src/Network/net_fdm.hxx``:

- ``FG_NET_FDM_VERSION = 24`` (FlightGear commit
  00efc0960f880b50ed25eba4bc15a0ff84abaf9f; the 2020.3 release line, and what
  JSBSim's ``FLIGHTGEAR`` output writes), 408 bytes;
- ``FG_NET_FDM_VERSION = 25`` (commit 4049acd84e6ce391184716d1020c456d389f919e,
  FlightGear's development line since 2020-10): the tank block gains
  ``tank_selected`` and four per-tank doubles (capacity, unusable, density,
  level), 552 bytes; everything the feel reads keeps its meaning.

The version is the packet's first word, so each datagram is decoded with the
layout it names (:func:`decode_fdm`); any other version is rejected and the
version counted, so a refusal can name it.

The controls go the other way through FlightGear's *generic* protocol
(``loader_rt.flight.generic``), not ``--native-ctrls``: FlightGear applies every
field of a native controls packet (throttle, magnetos, fuel selectors,
``/sim/speed-up`` ...), and a loader owns only a few flight controls.

and built with the ``construct`` library (as ``flightgear-python`` does, without
its ``multiprocess``/``requests`` dependencies). Both go on the wire in network
byte order (big endian) with the C compiler's natural alignment: the padding
a compiler inserts before an 8-byte double is written out as explicit
``_pad`` entries, so the table below *is* the wire layout (tests check each
offset against ``ctypes``' own C layout of the header). construct compiles
each layout once; the per-packet path is a lookup plus a precompiled parse.

Pure: no sockets here (``loader_rt.flight.udp`` owns the endpoint).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import construct as cs

JSBSIM_CUR_TIME = 1234567890
"""What JSBSim's ``FLIGHTGEAR`` output (``FGOutputFG::SocketDataFill``) writes in
``cur_time``, always; FlightGear writes the current Unix time. The packets that
carry it are JSBSim's, whose ``elevator_trim_tab`` is its pitch trim command."""

FDM_VERSIONS = (24, 25)
FDM_VERSION = 24
G_FT_PER_S2 = 9.80665 / 0.3048
KT_M_PER_S = 1852.0 / 3600.0

_TYPES: dict[str, Any] = {
    "u32": cs.Int32ub, "i32": cs.Int32sb, "f32": cs.Float32b, "f64": cs.Float64b,
}

# (name, C type, array length or 1). "_pad" entries are compiler alignment padding.
FDM_V24_LAYOUT: tuple[tuple[str, str, int], ...] = (
    ("version", "u32", 1), ("padding", "u32", 1),
    ("longitude", "f64", 1), ("latitude", "f64", 1), ("altitude", "f64", 1),
    ("agl", "f32", 1), ("phi", "f32", 1), ("theta", "f32", 1), ("psi", "f32", 1),
    ("alpha", "f32", 1), ("beta", "f32", 1),
    ("phidot", "f32", 1), ("thetadot", "f32", 1), ("psidot", "f32", 1),
    ("vcas", "f32", 1), ("climb_rate", "f32", 1),
    ("v_north", "f32", 1), ("v_east", "f32", 1), ("v_down", "f32", 1),
    ("v_wind_body_north", "f32", 1), ("v_wind_body_east", "f32", 1),
    ("v_wind_body_down", "f32", 1),
    ("A_X_pilot", "f32", 1), ("A_Y_pilot", "f32", 1), ("A_Z_pilot", "f32", 1),
    ("stall_warning", "f32", 1), ("slip_deg", "f32", 1),
    ("num_engines", "u32", 1), ("eng_state", "u32", 4), ("rpm", "f32", 4),
    ("fuel_flow", "f32", 4), ("fuel_px", "f32", 4), ("egt", "f32", 4), ("cht", "f32", 4),
    ("mp_osi", "f32", 4), ("tit", "f32", 4), ("oil_temp", "f32", 4), ("oil_px", "f32", 4),
    ("num_tanks", "u32", 1), ("fuel_quantity", "f32", 4),
    ("num_wheels", "u32", 1), ("wow", "u32", 3), ("gear_pos", "f32", 3),
    ("gear_steer", "f32", 3), ("gear_compression", "f32", 3),
    ("cur_time", "u32", 1), ("warp", "i32", 1), ("visibility", "f32", 1),
    ("elevator", "f32", 1), ("elevator_trim_tab", "f32", 1),
    ("left_flap", "f32", 1), ("right_flap", "f32", 1),
    ("left_aileron", "f32", 1), ("right_aileron", "f32", 1),
    ("rudder", "f32", 1), ("nose_wheel", "f32", 1),
    ("speedbrake", "f32", 1), ("spoilers", "f32", 1),
)

FDM_V25_TANKS: tuple[tuple[str, str, int], ...] = (
    ("tank_selected", "u32", 4),
    ("capacity_m3", "f64", 4), ("unusable_m3", "f64", 4),
    ("density_kgpm3", "f64", 4), ("level_m3", "f64", 4),
)
"""What v25 inserts after ``fuel_quantity`` (its doubles fall on 8-byte boundaries: no pad)."""


def _v25(layout: tuple[tuple[str, str, int], ...]) -> tuple[tuple[str, str, int], ...]:
    at = [n for n, _, _ in layout].index("fuel_quantity") + 1
    return layout[:at] + FDM_V25_TANKS + layout[at:]


FDM_V25_LAYOUT = _v25(FDM_V24_LAYOUT)
FDM_LAYOUTS = {24: FDM_V24_LAYOUT, 25: FDM_V25_LAYOUT}


def make_struct(layout: tuple[tuple[str, str, int], ...]) -> cs.Struct:
    """The construct ``Struct`` of a layout table."""
    fields = []
    for name, ctype, count in layout:
        t = _TYPES[ctype]
        fields.append(name / (t if count == 1 else cs.Array(count, t)))
    return cs.Struct(*fields)


def offsets(layout: tuple[tuple[str, str, int], ...]) -> dict[str, int]:
    """Byte offset of every field of a layout table."""
    out: dict[str, int] = {}
    at = 0
    for name, ctype, count in layout:
        out[name] = at
        at += _TYPES[ctype].sizeof() * count
    return out


FDM_STRUCTS = {v: make_struct(layout) for v, layout in FDM_LAYOUTS.items()}
FDM_SIZES = {v: st.sizeof() for v, st in FDM_STRUCTS.items()}
FDM_STRUCT = FDM_STRUCTS[FDM_VERSION]
FDM_SIZE = FDM_SIZES[FDM_VERSION]
_COMPILED = {v: st.compile() for v, st in FDM_STRUCTS.items()}
_FLOATS = {v: tuple(n for n, t, _ in layout if t in ("f32", "f64"))
           for v, layout in FDM_LAYOUTS.items()}


class Reject(enum.Enum):
    """Why a received datagram was not used (each is counted, none raises)."""

    SHORT = "short"
    OVERSIZE = "oversize"
    VERSION = "version"
    NONFINITE = "nonfinite"


@dataclass(frozen=True, slots=True)
class FdmSample:
    """The FGNetFDM fields the feel uses, in SI."""

    n_z_g: float
    """Pilot-station load factor ``-A_Z_pilot / g`` (body z is positive down)."""
    calibrated_airspeed_m_per_s: float
    """``vcas`` (sent in knots)."""
    altitude_m: float
    elevator_norm: float
    pitch_trim_norm: float
    """``elevator_trim_tab`` from JSBSim's ``FLIGHTGEAR`` output, which writes its pitch
    trim command (``fcs/pitch-trim-cmd-norm``) there; NaN from FlightGear, which
    writes ``/surface-positions/elevator-trim-tab-pos-norm`` there, a surface
    position none of its FDMs sets: not the pilot's trim. Told apart by
    :data:`JSBSIM_CUR_TIME`."""
    on_ground: bool
    version: int = FDM_VERSION


def packet_version(data: bytes) -> int | None:
    """The version word of an FGNetFDM datagram (``None`` if shorter than it)."""
    return int.from_bytes(data[:4], "big") if len(data) >= 4 else None


def decode_fdm(data: bytes) -> FdmSample | Reject:
    """Decode one FGNetFDM v24 or v25 datagram (by its version word), or say why
    it is rejected."""
    version = packet_version(data)
    if version is None:
        return Reject.SHORT
    size = FDM_SIZES.get(version)
    if size is None:
        return Reject.VERSION
    if len(data) < size:
        return Reject.SHORT
    if len(data) > size:
        return Reject.OVERSIZE
    p = _COMPILED[version].parse(data)
    for name in _FLOATS[version]:
        v = p[name]
        if isinstance(v, float):
            if not math.isfinite(v):
                return Reject.NONFINITE
        elif not all(math.isfinite(x) for x in v):
            return Reject.NONFINITE
    wheels = min(int(p["num_wheels"]), 3)
    return FdmSample(
        n_z_g=-p["A_Z_pilot"] / G_FT_PER_S2,
        calibrated_airspeed_m_per_s=p["vcas"] * KT_M_PER_S,
        altitude_m=p["altitude"],
        elevator_norm=p["elevator"],
        pitch_trim_norm=(p["elevator_trim_tab"] if p["cur_time"] == JSBSIM_CUR_TIME
                         else math.nan),
        on_ground=any(p["wow"][:wheels]),
        version=version,
    )


def build_fdm(version: int = FDM_VERSION, **fields: Any) -> bytes:
    """An FGNetFDM packet of ``version`` with ``fields`` set and every other field
    zero (for tests and for feeding an FG-compatible display)."""
    values: dict[str, Any] = {}
    for name, ctype, count in FDM_LAYOUTS[version]:
        zero: Any = 0.0 if ctype.startswith("f") else 0
        values[name] = fields.pop(name, zero if count == 1 else [zero] * count)
    if fields:
        raise KeyError(f"no FGNetFDM v{version} field {sorted(fields)[0]!r}")
    values["version"] = version
    return bytes(FDM_STRUCTS[version].build(values))
