"""Open the flight model a :class:`~loader_rt.flight.config.FlightConfig` asks for."""

from __future__ import annotations

from loader_rt.flight.config import FlightConfig
from loader_rt.flight.model import FlightModel


async def open_flight_model(config: FlightConfig, period_s: float, *,
                            wait_s: float = 5.0, wait_packets: int = 8) -> FlightModel:
    """The embedded JSBSim model (trimmed), or the UDP link once the simulator has
    sent ``wait_packets`` good packets within ``wait_s`` and, for up to ``wait_s``
    more, its trimmed condition has been measured (steady hands-off data: the bob
    weight's 1-g reference is then known before anything engages).

    One-line errors: ``ConfigError`` (unknown aircraft, untrimmable condition,
    bad link), ``FlightLinkError`` (host unknown, port in use, no data).
    """
    if config.link_spec is None:
        from loader_rt.flight.jsbsim_model import JSBSimModel
        return JSBSimModel(config, period_s)
    from loader_rt.flight.udp import UdpFlightModel
    model = await UdpFlightModel.open(config, period_s)
    try:
        await model.wait_for_packets(wait_packets, timeout_s=wait_s)
        await model.wait_for_trim(timeout_s=wait_s)
        model.check_trim_ownership()
    except BaseException:
        model.close()
        await model.wait_closed()
        raise
    return model
