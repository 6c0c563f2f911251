"""The link's Prometheus families (loader_rt.flight.link_metrics) from a live link on
loopback, read back through prometheus-client's own parser: state, packets, rejects
by kind, packet age, fades, controls; and the empty families without a link."""

from __future__ import annotations

import math
import socket
from typing import Any

import pytest
from fg_reference import FGNetFDM
from prometheus_client.exposition import generate_latest
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.registry import Collector

from loader_rt.flight.config import FlightConfig
from loader_rt.flight.link_metrics import link_families
from loader_rt.flight.model import ControlInput, Controls
from loader_rt.flight.udp import UdpFlightModel
from loader_rt.messages import Axis
from loader_rt.runtime.exporter import LABEL

G_FT = 9.80665 / 0.3048


class _One(Collector):
    def __init__(self, model: Any) -> None:
        self.model = model

    def collect(self):  # type: ignore[no-untyped-def]
        yield from link_families("sim", self.model, label=LABEL)


def scrape(model: Any) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    text = generate_latest(_One(model)).decode()  # type: ignore[arg-type]
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for fam in text_string_to_metric_families(text) for s in fam.samples}


def lab(**extra: str) -> tuple[tuple[str, str], ...]:
    """The sorted label pairs of a series of the ``sim`` exporter."""
    return tuple(sorted({LABEL: "sim", **extra}.items()))


def packet(n_z: float) -> bytes:
    p = FGNetFDM()
    p.version, p.A_Z_pilot, p.vcas, p.altitude = 24, -n_z * G_FT, 300.0, 3048.0
    return bytes(p)


def test_without_a_link_every_family_is_there_with_no_series() -> None:
    text = generate_latest(_One(None)).decode()  # type: ignore[arg-type]
    assert "# TYPE loader_rt_flight_link_state gauge" in text
    assert "# TYPE loader_rt_flight_link_rejects_total counter" in text
    assert scrape(None) == {}


@pytest.mark.asyncio
async def test_a_live_link_scraped() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    fdm_port = s.getsockname()[1]
    s.close()
    model = await UdpFlightModel.open(FlightConfig(link=f"fg:127.0.0.1:{fdm_port}:9"), 0.01)
    try:
        inst = lab()
        m = scrape(model)
        assert m[("loader_rt_flight_link_state", lab(loader_rt_flight_link_state="waiting"))] == 1.0
        assert math.isnan(m[("loader_rt_flight_link_age_seconds", inst)])
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for data in (packet(1.0), packet(40.0), b"\x00\x00\x00\x1a" + bytes(404), packet(1.0)):
            tx.sendto(data, ("127.0.0.1", fdm_port))
        tx.close()
        await model.wait_for_packets(2, timeout_s=5)
        model.step(Controls(0.0, {Axis.PITCH: ControlInput(0.0)}))
        m = scrape(model)
        assert m[("loader_rt_flight_link_state", lab(loader_rt_flight_link_state="live"))] == 1.0
        assert m[("loader_rt_flight_link_packets_total", inst)] == 2.0
        assert m[("loader_rt_flight_link_rejects_total", lab(kind="n_z_range"))] == 1.0
        assert m[("loader_rt_flight_link_rejects_total", lab(kind="version"))] == 1.0
        assert m[("loader_rt_flight_link_rejects_total", lab(kind="q_rate"))] == 0.0
        assert 0.0 <= m[("loader_rt_flight_link_age_seconds", inst)] < 60.0
        assert m[("loader_rt_flight_n_z", inst)] == pytest.approx(1.0, rel=1e-6)
        assert m[("loader_rt_flight_link_controls_total", lab(result="sent"))] == 1.0
        assert m[("loader_rt_flight_link_fades_total", inst)] == 0.0
    finally:
        model.close()


@pytest.mark.asyncio
async def test_promtool_accepts_the_link_families() -> None:
    import shutil
    import subprocess

    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("promtool (Debian package prometheus) not installed")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    model = await UdpFlightModel.open(FlightConfig(link=f"fg:127.0.0.1:{port}:9"), 0.01)
    try:
        text = generate_latest(_One(model))  # type: ignore[arg-type]
    finally:
        model.close()
    done = subprocess.run([promtool, "check", "metrics"], input=text, capture_output=True,
                          timeout=30, check=False)
    assert done.returncode == 0, done.stdout.decode() + done.stderr.decode()
