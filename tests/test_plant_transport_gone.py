"""A transport that goes away under an emulated loader's send (python-can-remote's
server stopped mid-send: ``Connection reset by peer``) stays a ``BusClosedError`` (the
plant's exit 3, ``bus lost``), not a generic bus error (exit 2): injected with a bus
whose writer raises, for the DBC's virtual loader and each emulated drive."""

from __future__ import annotations

from typing import Any

import pytest

from loader_rt.config import load_profile
from loader_rt.errors import BusClosedError
from loader_rt.plant.cia402_node import EmulatedCia402
from loader_rt.plant.moteus_node import EmulatedMoteus
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.odrive_node import EmulatedOdrive


class GoneBus:
    """Receives nothing; every send finds the transport gone."""

    channel_info = "gone"

    def recv(self, timeout: float | None = None) -> None:
        return None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        raise BusClosedError("CAN bus gone is gone: [Errno 104] Connection reset by peer")


@pytest.mark.parametrize(("node", "profile"), [
    (VirtualLoader, "dms-pitch"), (EmulatedOdrive, "dms-pitch-odrive"),
    (EmulatedCia402, "dms-pitch-cia402"),
])
def test_a_send_into_a_gone_transport_is_bus_closed(node: Any, profile: str) -> None:
    loader = node(load_profile(profile), GoneBus())
    with pytest.raises(BusClosedError, match="is gone"):
        for k in range(200):  # (its first frames: a state, a heartbeat, a boot-up)
            loader.sample(k * 1e-3)


def test_the_emulated_moteus_reply_into_a_gone_transport_is_bus_closed() -> None:
    """The moteus answers only a query: one waits for it."""
    from loader_rt.bus import make_frame
    from loader_rt.moteus import protocol as p

    class Queried(GoneBus):
        def __init__(self) -> None:
            self.sent = False

        def recv(self, timeout: float | None = None) -> Any:
            if self.sent:
                return None
            self.sent = True
            return make_frame(p.arbitration_id(0, 1), p.query_frame(), fd=True, extended=True)

    loader = EmulatedMoteus(load_profile("dms-pitch-moteus"), Queried())
    with pytest.raises(BusClosedError, match="is gone"):
        for k in range(10):
            loader.sample(k * 1e-3)
