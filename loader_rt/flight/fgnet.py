"""FlightGear's native network packets, written as data (FGNetFDM v24, FGNetCtrls v27).

The layouts are FlightGear's C structs, transcribed field by field from

- ``src/Network/net_fdm.hxx`` (``FG_NET_FDM_VERSION = 24``; FlightGear commit
  00efc0960f880b50ed25eba4bc15a0ff84abaf9f), 408 bytes;
- ``src/Network/net_ctrls.hxx`` (``FG_NET_CTRLS_VERSION = 27``; FlightGear commit
  619226e9d069d2a3e8ebf8658fb5441ca8a2c233), 744 bytes,

and built with the ``construct`` library (as ``flightgear-python`` does, without
its ``multiprocess``/``requests`` dependencies). Both go on the wire in network
byte order (big endian) with the C compiler's natural alignment: the padding
a compiler inserts before an 8-byte double is written out as explicit
``_pad`` entries, so the table below *is* the wire layout (tests check each
offset against ``ctypes``' own C layout of the header).

The per-packet path is a lookup plus a precompiled pack: construct compiles
each struct once; the controls packet is built once as a template and only
its flight-control doubles are packed into a copy per frame.

Pure: no sockets here (``loader_rt.flight.udp`` owns the endpoint).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Any

import construct as cs

FDM_VERSION = 24
CTRLS_VERSION = 27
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

CTRLS_V27_LAYOUT: tuple[tuple[str, str, int], ...] = (
    ("version", "u32", 1), ("_pad0", "u32", 1),
    ("aileron", "f64", 1), ("elevator", "f64", 1), ("rudder", "f64", 1),
    ("aileron_trim", "f64", 1), ("elevator_trim", "f64", 1), ("rudder_trim", "f64", 1),
    ("flaps", "f64", 1), ("spoilers", "f64", 1), ("speedbrake", "f64", 1),
    ("flaps_power", "u32", 1), ("flap_motor_ok", "u32", 1),
    ("num_engines", "u32", 1), ("master_bat", "u32", 4), ("master_alt", "u32", 4),
    ("magnetos", "u32", 4), ("starter_power", "u32", 4), ("_pad1", "u32", 1),
    ("throttle", "f64", 4), ("mixture", "f64", 4), ("condition", "f64", 4),
    ("fuel_pump_power", "u32", 4), ("prop_advance", "f64", 4),
    ("feed_tank_to", "u32", 4), ("reverse", "u32", 4),
    ("engine_ok", "u32", 4), ("mag_left_ok", "u32", 4), ("mag_right_ok", "u32", 4),
    ("spark_plugs_ok", "u32", 4), ("oil_press_status", "u32", 4), ("fuel_pump_ok", "u32", 4),
    ("num_tanks", "u32", 1), ("fuel_selector", "u32", 8), ("xfer_pump", "u32", 5),
    ("cross_feed", "u32", 1), ("_pad2", "u32", 1),
    ("brake_left", "f64", 1), ("brake_right", "f64", 1),
    ("copilot_brake_left", "f64", 1), ("copilot_brake_right", "f64", 1),
    ("brake_parking", "f64", 1),
    ("gear_handle", "u32", 1), ("master_avionics", "u32", 1),
    ("comm_1", "f64", 1), ("comm_2", "f64", 1), ("nav_1", "f64", 1), ("nav_2", "f64", 1),
    ("wind_speed_kt", "f64", 1), ("wind_dir_deg", "f64", 1), ("turbulence_norm", "f64", 1),
    ("temp_c", "f64", 1), ("press_inhg", "f64", 1),
    ("hground", "f64", 1), ("magvar", "f64", 1),
    ("icing", "u32", 1), ("speedup", "u32", 1), ("freeze", "u32", 1),
    ("reserved", "u32", 25),
)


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


FDM_STRUCT = make_struct(FDM_V24_LAYOUT)
CTRLS_STRUCT = make_struct(CTRLS_V27_LAYOUT)
FDM_SIZE = FDM_STRUCT.sizeof()
CTRLS_SIZE = CTRLS_STRUCT.sizeof()
_FDM_COMPILED = FDM_STRUCT.compile()
_CTRLS_OFF = offsets(CTRLS_V27_LAYOUT)
_FDM_FLOATS = tuple(n for n, t, _ in FDM_V24_LAYOUT if t in ("f32", "f64"))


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
    """``elevator_trim_tab`` (JSBSim sends its pitch trim command here)."""
    on_ground: bool


def decode_fdm(data: bytes) -> FdmSample | Reject:
    """Decode one FGNetFDM v24 datagram, or say why it is rejected."""
    if len(data) < 4:
        return Reject.SHORT
    if int.from_bytes(data[:4], "big") != FDM_VERSION:
        return Reject.VERSION
    if len(data) < FDM_SIZE:
        return Reject.SHORT
    if len(data) > FDM_SIZE:
        return Reject.OVERSIZE
    p = _FDM_COMPILED.parse(data)
    for name in _FDM_FLOATS:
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
        pitch_trim_norm=p["elevator_trim_tab"],
        on_ground=any(p["wow"][:wheels]),
    )


def build_fdm(**fields: Any) -> bytes:
    """An FGNetFDM v24 packet with ``fields`` set and every other field zero
    (for tests and for feeding an FG-compatible display)."""
    values: dict[str, Any] = {}
    for name, ctype, count in FDM_V24_LAYOUT:
        zero: Any = 0.0 if ctype.startswith("f") else 0
        values[name] = fields.pop(name, zero if count == 1 else [zero] * count)
    if fields:
        raise KeyError(f"no FGNetFDM field {sorted(fields)[0]!r}")
    values.setdefault("version", FDM_VERSION)
    if values["version"] == 0:
        values["version"] = FDM_VERSION
    return bytes(FDM_STRUCT.build(values))


def _ctrls_template() -> bytes:
    values: dict[str, Any] = {}
    for name, ctype, count in CTRLS_V27_LAYOUT:
        zero: Any = 0.0 if ctype.startswith("f") else 0
        values[name] = zero if count == 1 else [zero] * count
    values["version"] = CTRLS_VERSION
    return bytes(CTRLS_STRUCT.build(values))


_CTRLS_TEMPLATE = _ctrls_template()
_CTRL_DOUBLES = struct.Struct(">6d")  # aileron .. rudder_trim, contiguous in the header
assert _CTRLS_OFF["rudder_trim"] - _CTRLS_OFF["aileron"] == 5 * 8


class CtrlsBuilder:
    """Builds FGNetCtrls v27 packets: template once, six doubles per frame."""

    def __init__(self) -> None:
        self._buf = bytearray(_CTRLS_TEMPLATE)
        self._at = _CTRLS_OFF["aileron"]

    def build(self, *, aileron: float = 0.0, elevator: float = 0.0, rudder: float = 0.0,
              aileron_trim: float = 0.0, elevator_trim: float = 0.0,
              rudder_trim: float = 0.0) -> bytes:
        """The packet with the flight controls (normalised, FlightGear signs) set."""
        _CTRL_DOUBLES.pack_into(self._buf, self._at, aileron, elevator, rudder,
                                aileron_trim, elevator_trim, rudder_trim)
        return bytes(self._buf)


def decode_ctrls(data: bytes) -> Any:
    """Parse a whole FGNetCtrls v27 packet (construct ``Container``; for tests and tools)."""
    return CTRLS_STRUCT.parse(data)
