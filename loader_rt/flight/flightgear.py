"""The FlightGear wire: FGNetFDM in (v24, v25), generic-protocol controls out (pure).

One of the two wire formats :class:`~loader_rt.flight.udp.UdpFlightModel` speaks
(the other is ``loader_rt.flight.xplane``). What is read from where:

- ``n_z``: ``-A_Z_pilot / g`` (pilot-station body z acceleration, ft/s^2);
- calibrated airspeed: ``vcas`` (kt); altitude: ``altitude`` (m);
- dynamic pressure: none in FGNetFDM, computed from ``vcas`` and altitude in
  an ISA atmosphere (``loader_rt.flight.atmosphere``);
- pitch trim: ``elevator_trim_tab``. JSBSim's ``FLIGHTGEAR`` output writes its
  ``fcs/pitch-trim-cmd-norm`` there; a real FlightGear writes
  ``/surface-positions/elevator-trim-tab-pos-norm``, which its FDMs do not set,
  so FlightGear's trim reads 0. Either way it is only *read*: the controls
  record carries trim only when the profile owns it (``flight.owns_trim``);
- on ground: any of the first ``num_wheels`` ``wow``.
"""

from __future__ import annotations

from collections.abc import Mapping

from loader_rt.flight.atmosphere import dynamic_pressure_from_cas_pa
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.fgnet import FDM_VERSIONS, Reject, decode_fdm, packet_version
from loader_rt.flight.generic import GenericControls
from loader_rt.flight.link import LinkSample, WireReject


class FlightGearWire:
    """Decode FGNetFDM datagrams; build the generic-protocol controls record."""

    data_name = "FGNetFDM " + "/".join(f"v{v}" for v in FDM_VERSIONS)

    def __init__(self, config: FlightConfig) -> None:
        self.record = GenericControls(config.controls, config.owns_trim)
        self.owns_trim = config.owns_trim

    def decode(self, data: bytes) -> LinkSample | WireReject | None:
        result = decode_fdm(data)
        if isinstance(result, Reject):
            return WireReject(result.value, packet_version(data)
                              if result is Reject.VERSION else None)
        return LinkSample(
            n_z_g=result.n_z_g,
            calibrated_airspeed_m_per_s=result.calibrated_airspeed_m_per_s,
            dynamic_pressure_pa=dynamic_pressure_from_cas_pa(
                result.calibrated_airspeed_m_per_s, result.altitude_m),
            altitude_m=result.altitude_m,
            pitch_trim_norm=result.pitch_trim_norm,
            on_ground=result.on_ground,
            elevator_norm=result.elevator_norm,
        )

    def start(self) -> list[bytes]:
        """Nothing to ask for: FlightGear streams its FDM packets once started."""
        return []

    def controls(self, surfaces: Mapping[str, float], trim_norm: float | None) -> list[bytes]:
        """The record for ``surfaces`` (normalised, FlightGear signs) and the owned trim
        (none while an owned trim is not known yet: the record would write 0)."""
        values = dict(surfaces)
        if self.owns_trim:
            if trim_norm is None:
                return []
            values["elevator_trim"] = trim_norm
        return [self.record.build(values)]

    def neutral(self, trim_norm: float | None) -> list[bytes]:
        """Neutral surfaces (the trim, if owned, left where it is)."""
        return self.controls({}, trim_norm)

    def stop(self, trim_norm: float | None) -> list[bytes]:
        """Neutral surfaces once, on exit."""
        return self.neutral(trim_norm)
