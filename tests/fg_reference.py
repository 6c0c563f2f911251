"""FlightGear's native packets as ctypes structures: an independent route to
the wire layout, transcribed from the C headers (net_fdm.hxx v24,
v25). ctypes lays the fields out with the platform C compiler's natural
alignment, so a padding slip in loader_rt.flight.fgnet's hand-written table
shows up as an offset mismatch. And FlightGear's generic-protocol input
(GenericInput), read from generic.cxx: how FlightGear applies the controls we
send, used by the tests and by the JSBSim peer process (tests/fg_peer.py).
"""

from __future__ import annotations

import ctypes as C
import struct
from typing import ClassVar

u32, i32, f32, f64 = C.c_uint32, C.c_int32, C.c_float, C.c_double


class FGNetFDM(C.BigEndianStructure):
    _fields_ = [
        ("version", u32), ("padding", u32),
        ("longitude", f64), ("latitude", f64), ("altitude", f64),
        ("agl", f32), ("phi", f32), ("theta", f32), ("psi", f32), ("alpha", f32), ("beta", f32),
        ("phidot", f32), ("thetadot", f32), ("psidot", f32), ("vcas", f32), ("climb_rate", f32),
        ("v_north", f32), ("v_east", f32), ("v_down", f32),
        ("v_wind_body_north", f32), ("v_wind_body_east", f32), ("v_wind_body_down", f32),
        ("A_X_pilot", f32), ("A_Y_pilot", f32), ("A_Z_pilot", f32),
        ("stall_warning", f32), ("slip_deg", f32),
        ("num_engines", u32), ("eng_state", u32 * 4), ("rpm", f32 * 4), ("fuel_flow", f32 * 4),
        ("fuel_px", f32 * 4), ("egt", f32 * 4), ("cht", f32 * 4), ("mp_osi", f32 * 4),
        ("tit", f32 * 4), ("oil_temp", f32 * 4), ("oil_px", f32 * 4),
        ("num_tanks", u32), ("fuel_quantity", f32 * 4),
        ("num_wheels", u32), ("wow", u32 * 3), ("gear_pos", f32 * 3), ("gear_steer", f32 * 3),
        ("gear_compression", f32 * 3),
        ("cur_time", u32), ("warp", i32), ("visibility", f32),
        ("elevator", f32), ("elevator_trim_tab", f32), ("left_flap", f32), ("right_flap", f32),
        ("left_aileron", f32), ("right_aileron", f32), ("rudder", f32), ("nose_wheel", f32),
        ("speedbrake", f32), ("spoilers", f32),
    ]


class FGNetFDM25(C.BigEndianStructure):
    """net_fdm.hxx at FG_NET_FDM_VERSION 25 (FlightGear commit 4049acd84e6c)."""

    _fields_ = [
        *FGNetFDM._fields_[:[n for n, _ in FGNetFDM._fields_].index("fuel_quantity") + 1],
        ("tank_selected", u32 * 4), ("capacity_m3", f64 * 4), ("unusable_m3", f64 * 4),
        ("density_kgpm3", f64 * 4), ("level_m3", f64 * 4),
        *FGNetFDM._fields_[[n for n, _ in FGNetFDM._fields_].index("num_wheels"):],
    ]


# ----------------------------------------------------------------- the generic protocol


class GenericInput:
    """A FlightGear generic-protocol ``<input>`` applied as FlightGear's
    ``FGGeneric`` does (``src/Network/generic.cxx``, read from its source, not from
    loader-rt): ``binary_mode``, ``byte_order`` (default network), one chunk per
    ``<chunk>`` (``type`` int/bool/float/double/byte/word, default int), the record
    length the sum of the chunk sizes; a datagram of another length is not applied;
    each value becomes ``offset + factor * value``, clipped to ``[min, max]`` when
    ``max > min``, written to ``node``. Only binary input is needed here."""

    SIZES: ClassVar[dict[str, tuple[str, int]]] = {"bool": ("?", 1), "boolean": ("?", 1), "float": ("f", 4), "double": ("d", 8),
             "byte": ("b", 1), "word": ("h", 2), "int": ("i", 4), "fixed": ("i", 4)}

    def __init__(self, path: str) -> None:
        import xml.etree.ElementTree as ET

        root = ET.parse(path).getroot()
        inp = root.find("generic/input")
        assert inp is not None, f"{path}: no generic/input"
        assert (inp.findtext("binary_mode") or "").strip() == "true", "binary protocol expected"
        order = (inp.findtext("byte_order") or "network").strip()
        self.endian = ">" if order == "network" else "="
        self.chunks = []
        for chunk in inp.findall("chunk"):
            kind = (chunk.findtext("type") or "int").strip()
            code, _ = self.SIZES.get(kind, ("i", 4))
            self.chunks.append({
                "node": (chunk.findtext("node") or "/null").strip(), "code": code,
                "kind": kind, "offset": float(chunk.findtext("offset") or 0.0),
                "factor": float(chunk.findtext("factor") or 1.0),
                "min": float(chunk.findtext("min") or 0.0),
                "max": float(chunk.findtext("max") or 0.0)})
        self.record_length = sum(self.SIZES.get(c["kind"], ("i", 4))[1] for c in self.chunks)
        self.struct = struct.Struct(self.endian + "".join(c["code"] for c in self.chunks))

    def apply(self, data: bytes, props: dict[str, float]) -> bool:
        """Write one record into ``props``; False (nothing written) for a wrong length."""
        if len(data) != self.record_length:
            return False
        for c, raw in zip(self.chunks, self.struct.unpack(data), strict=True):
            v = float(raw) / 65536.0 if c["kind"] == "fixed" else float(raw)
            value = c["offset"] + c["factor"] * v
            if c["max"] > c["min"]:
                value = min(max(value, c["min"]), c["max"])
            props[c["node"]] = value
        return True


def flightgear_properties() -> dict[str, float]:
    """A cockpit as FlightGear's property tree holds it in flight: engines running,
    fuel on, electrics on, gear up, sea-level pressure, real time (what a native
    controls packet full of zeros would have destroyed)."""
    props = {
        "/controls/flight/elevator": 0.0, "/controls/flight/aileron": 0.0,
        "/controls/flight/rudder": 0.0, "/controls/flight/elevator-trim": -0.12,
        "/controls/flight/aileron-trim": 0.01, "/controls/flight/rudder-trim": -0.02,
        "/controls/flight/flaps": 0.0, "/controls/flight/speedbrake": 0.0,
        "/controls/gear/gear-down": 0.0, "/controls/gear/brake-parking": 0.0,
        "/controls/electric/battery-switch": 1.0, "/controls/switches/master-avionics": 1.0,
        "/environment/pressure-sea-level-inhg": 29.92, "/sim/speed-up": 1.0,
        "/sim/freeze/master": 0.0,
    }
    for e in range(2):
        props.update({f"/controls/engines/engine[{e}]/throttle": 0.85,
                      f"/controls/engines/engine[{e}]/mixture": 1.0,
                      f"/controls/engines/engine[{e}]/magnetos": 3.0,
                      f"/controls/electric/engine[{e}]/generator": 1.0,
                      f"/controls/fuel/tank[{e}]/fuel_selector": 1.0,
                      f"/controls/engines/engine[{e}]/feed_tank": float(e)})
    return props
