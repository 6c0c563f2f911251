"""What the project DBC's link hands its frame sink (``run --log``) for frames the DBC
has no use for: a remote (RTR) request is counted and logged as the request it is (RTR
bit and DLC), not as a data frame of no bytes, and not dropped from the log."""

from __future__ import annotations

import uuid
from typing import Any

from loader_rt.bus import make_remote_frame, open_bus
from loader_rt.config import BusConfig, load_profile
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.loop import FeelLoop


def test_a_received_rtr_is_counted_and_logged_as_a_remote_request() -> None:
    config = BusConfig(interface="virtual", channel=f"dbc-rtr-{uuid.uuid4().hex}")
    other, node = open_bus(config), open_bus(config)
    logged: list[tuple[Any, ...]] = []

    def sink(arb_id: int, data: bytes, t: float, is_rx: bool, /,
             remote_dlc: int | None = None) -> None:
        logged.append((arb_id, data, is_rx, remote_dlc))

    try:
        clock = SimulatedClock()
        loop = FeelLoop(load_profile("dms-pitch"), node, clock=clock, sink=sink)
        other.send(make_remote_frame(0x321, 8))
        loop.link.receive(clock.now())
        assert loop.rx_errors["remote_frame"] == 1
        assert [entry for entry in logged if entry[2]] == [(0x321, b"", True, 8)]
    finally:
        other.shutdown()
        node.shutdown()
