"""The X-Plane 11/12 wire: RREF subscriptions in, DREF writes out (pure).

X-Plane's UDP interface (``Instructions/X-Plane SPECS from Austin/Exchanging
Data with X-Plane.rtfd`` in every X-Plane install), little endian:

- ``RREF`` request, 413 bytes: ``"RREF\\0"``, ``int32 freq_hz``, ``int32 index``,
  ``char dataref[400]`` (NUL padded). X-Plane then sends, to the request's
  source address, ``"RREF"`` + one byte + ``n`` pairs ``(int32 index, float32
  value)``; ``freq_hz = 0`` ends the subscription;
- ``DREF`` write, 509 bytes: ``"DREF\\0"``, ``float32 value``,
  ``char dataref[500]`` (NUL padded).

What is read from where (every value the simulator's own):

=======================  ==================================================
n_z                      ``sim/flightmodel/forces/g_nrml`` (g, +1 level)
calibrated airspeed      ``sim/flightmodel/position/indicated_airspeed`` (kt)
dynamic pressure         ``0.5 rho V^2``: ``sim/weather/rho`` (kg/m^3) and
                         ``sim/flightmodel/position/true_airspeed`` (m/s)
altitude                 ``sim/flightmodel/position/elevation`` (m MSL)
pitch trim               ``sim/cockpit2/controls/elevator_trim`` (+1 nose up;
                         reported with the FlightGear/JSBSim sign, + nose down)
on ground                ``sim/flightmodel/failures/onground_any``
=======================  ==================================================

Writes: ``sim/joystick/yoke_pitch_ratio`` (+1 full pull), ``yoke_roll_ratio``
(+1 right), ``yoke_heading_ratio`` (+1 right pedal) for the owned axes only,
each with its ``sim/operation/override/override_joystick_pitch``/``_roll``/
``_heading`` set to 1 when the first controls go out (X-Plane then ignores
the hardware on that axis, and only that axis) and back to 0 on exit, after
one neutral write; the trim (``elevator_trim``) only when the profile owns it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping

from loader_rt.flight.config import FlightConfig
from loader_rt.flight.link import LinkSample, WireReject

KT_M_PER_S = 1852.0 / 3600.0
RREF_NAME_BYTES = 400
DREF_NAME_BYTES = 500
RREF_REQUEST_SIZE = 5 + 8 + RREF_NAME_BYTES
DREF_SIZE = 5 + 4 + DREF_NAME_BYTES

SUBSCRIPTIONS = (
    "sim/flightmodel/forces/g_nrml",
    "sim/flightmodel/position/indicated_airspeed",
    "sim/flightmodel/position/true_airspeed",
    "sim/weather/rho",
    "sim/flightmodel/position/elevation",
    "sim/cockpit2/controls/elevator_trim",
    "sim/flightmodel/failures/onground_any",
)
"""The RREF subscriptions; a dataref's index is its place here."""
N_Z, KIAS, TAS, RHO, ELEVATION, TRIM, ON_GROUND = range(len(SUBSCRIPTIONS))

YOKE = {"elevator": "sim/joystick/yoke_pitch_ratio",
        "aileron": "sim/joystick/yoke_roll_ratio",
        "rudder": "sim/joystick/yoke_heading_ratio"}
OVERRIDE = {"elevator": "sim/operation/override/override_joystick_pitch",
            "aileron": "sim/operation/override/override_joystick_roll",
            "rudder": "sim/operation/override/override_joystick_heading"}
TRIM_DREF = "sim/cockpit2/controls/elevator_trim"
SIGN = {"elevator": -1.0, "aileron": 1.0, "rudder": 1.0}
"""X-Plane's yoke ratio per FlightGear/JSBSim surface command (elevator +1 is
nose down there; a yoke pitch ratio of +1 is a full pull)."""

_PAIR = struct.Struct("<if")
_RREF_HEAD = struct.Struct("<5sii")
_DREF_HEAD = struct.Struct("<5sf")


def rref_request(dataref: str, index: int, freq_hz: int) -> bytes:
    """An RREF subscription (``freq_hz = 0``: unsubscribe)."""
    name = dataref.encode("ascii")
    if len(name) >= RREF_NAME_BYTES:
        raise ValueError(f"dataref too long for RREF: {dataref!r}")
    return _RREF_HEAD.pack(b"RREF\0", freq_hz, index) + name.ljust(RREF_NAME_BYTES, b"\0")


def dref(dataref: str, value: float) -> bytes:
    """A DREF write of ``value`` to ``dataref``."""
    name = dataref.encode("ascii")
    if len(name) >= DREF_NAME_BYTES:
        raise ValueError(f"dataref too long for DREF: {dataref!r}")
    return _DREF_HEAD.pack(b"DREF\0", value) + name.ljust(DREF_NAME_BYTES, b"\0")


def rref_values(data: bytes) -> list[tuple[int, float]] | WireReject:
    """The ``(index, value)`` pairs of an RREF answer, or why it is not one."""
    if len(data) < 5 or data[:4] != b"RREF" or (len(data) - 5) % _PAIR.size:
        return WireReject("malformed")
    return [p for p in _PAIR.iter_unpack(data[5:])]


class XPlaneWire:
    """Keeps the newest value of every subscription; a sample per RREF answer
    that carries ``g_nrml`` once every subscription has been seen."""

    data_name = "X-Plane RREF"

    def __init__(self, config: FlightConfig) -> None:
        self.controls_owned = config.controls
        self.owns_trim = config.owns_trim
        self.rate_hz = config.rref_rate_hz
        self._values: list[float | None] = [None] * len(SUBSCRIPTIONS)
        self._overridden = False

    def decode(self, data: bytes) -> LinkSample | WireReject | None:
        """A sample, a reject, or ``None`` (an answer without ``g_nrml``, or before
        every subscription has answered: kept, nothing to use yet)."""
        pairs = rref_values(data)
        if isinstance(pairs, WireReject):
            return pairs
        values = self._values
        seen_n_z = False
        for index, value in pairs:
            if not 0 <= index < len(values):
                continue  # another client's subscription on this port
            if not math.isfinite(value):
                return WireReject("nonfinite")
            values[index] = value
            seen_n_z |= index == N_Z
        if not seen_n_z or any(v is None for v in values):
            return None
        v = [float(x) for x in values if x is not None]
        return LinkSample(
            n_z_g=v[N_Z],
            calibrated_airspeed_m_per_s=v[KIAS] * KT_M_PER_S,
            dynamic_pressure_pa=0.5 * v[RHO] * v[TAS] * v[TAS],
            altitude_m=v[ELEVATION],
            pitch_trim_norm=-v[TRIM],
            on_ground=v[ON_GROUND] >= 0.5,
        )

    def start(self) -> list[bytes]:
        """Every subscription, and the overrides once set (sent again while X-Plane
        is silent: a restarted X-Plane has forgotten both)."""
        out = [rref_request(name, i, self.rate_hz) for i, name in enumerate(SUBSCRIPTIONS)]
        if self._overridden:
            out += [dref(OVERRIDE[c], 1.0) for c in self.controls_owned]
        return out

    def controls(self, surfaces: Mapping[str, float], trim_norm: float | None) -> list[bytes]:
        """DREF writes of the owned yoke ratios (the overrides first, once), and the
        owned trim (FlightGear/JSBSim sign in, X-Plane's out)."""
        out = []
        if not self._overridden:
            out += [dref(OVERRIDE[c], 1.0) for c in self.controls_owned]
            self._overridden = True
        out += [dref(YOKE[c], SIGN[c] * surfaces.get(c, 0.0)) for c in self.controls_owned]
        if self.owns_trim and trim_norm is not None:
            out.append(dref(TRIM_DREF, -trim_norm))
        return out

    def stop(self, trim_norm: float | None) -> list[bytes]:
        """Neutral yoke once, the overrides released, the subscriptions ended."""
        out = [dref(YOKE[c], 0.0) for c in self.controls_owned]
        if self._overridden:
            out += [dref(OVERRIDE[c], 0.0) for c in self.controls_owned]
            self._overridden = False
        out += [rref_request(name, i, 0) for i, name in enumerate(SUBSCRIPTIONS)]
        return out

    def neutral(self, trim_norm: float | None) -> list[bytes]:
        """The owned yoke ratios at 0 (a fading link), overrides kept."""
        return [dref(YOKE[c], 0.0) for c in self.controls_owned] if self._overridden else []
