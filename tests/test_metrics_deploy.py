"""The facility files: every metric the Grafana dashboard queries is one the daemon or
the plant exports (names taken from a real run's exposition), the dashboard is
well-formed for import, and the Prometheus example keeps the daemons' instance label."""

from __future__ import annotations

import asyncio
import json
import os
import re
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.exposition import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from loader_rt.bus import open_bus
from loader_rt.config import BusConfig, load_profile
from loader_rt.plant.node import VirtualLoader
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.exporter import DaemonCollector, PlantCollector
from loader_rt.runtime.metrics import BusTally, _extra_collectors
from loader_rt.runtime.timing import FrameStats

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DASHBOARD = DEPLOY / "grafana" / "loader-rt.json"


def _names(*collectors: Any) -> set[str]:
    """Every series name the collectors expose, from the ``# TYPE`` lines (a family with
    no series yet, e.g. no rejected frames, is still one the dashboard may query)."""
    out: set[str] = set()
    for c in collectors:
        text = generate_latest(c).decode()
        list(text_string_to_metric_families(text))  # the text parses
        for name, kind in re.findall(r"^# TYPE (\S+) (\w+)$", text, flags=re.M):
            out.add(name)
            if kind == "histogram":
                out.update(f"{name}_{suffix}" for suffix in ("bucket", "count", "sum"))
    return out


@pytest.fixture(scope="module")
def exported() -> set[str]:
    profile = load_profile("three-axis-1khz")
    daemon = Daemon(profile, RunOptions(sim=True, simulated_clock=True, duration_s=0.3,
                                        pilot="step:20"), say=lambda _t: None)
    asyncio.run(daemon.run())
    assert daemon.scheduler is not None
    stats = daemon.scheduler.stats
    tally = BusTally()
    tally(0x100, bytes(8), 0.0, True)
    run = DaemonCollector("x", loop=lambda: daemon.loop, stats=lambda: stats,
                          log=lambda: None, tally=tally, bitrate_bps=1e6)
    bus = open_bus(BusConfig(interface="loader-rt-inproc", channel=f"deploy-{os.getpid()}"))
    try:
        loader = VirtualLoader(profile, bus)
        loader.sample(0.0)
        plant = PlantCollector("x", loader=lambda: loader, stats=FrameStats)
        return _names(run, plant, *_extra_collectors(True, "x"))
    finally:
        bus.shutdown()


def _exprs(panels: list[dict[str, Any]]) -> list[str]:
    return [t["expr"] for p in panels for t in p.get("targets", [])]


def test_every_dashboard_query_names_an_exported_metric(exported: set[str]) -> None:
    dash = json.loads(DASHBOARD.read_text())
    used = {m for e in _exprs(dash["panels"])
            for m in re.findall(r"\b((?:loader_rt|process)_[a-z0-9_]+)\b", e)}
    assert used, "the dashboard queries nothing"
    assert used <= exported, f"not exported: {sorted(used - exported)}"
    for var in dash["templating"]["list"]:
        for m in re.findall(r"\b(loader_rt_[a-z0-9_]+)\b", json.dumps(var.get("query", ""))):
            assert m in exported


def test_dashboard_is_importable() -> None:
    dash = json.loads(DASHBOARD.read_text())
    assert dash["uid"] == "loader-rt" and dash["schemaVersion"] >= 36
    ids = [p["id"] for p in dash["panels"]]
    assert len(ids) == len(set(ids))
    names = {v["name"] for v in dash["templating"]["list"]}
    assert {"datasource", "instance", "axis"} <= names
    for p in dash["panels"]:
        assert {"h", "w", "x", "y"} <= set(p["gridPos"]) and p["gridPos"]["x"] + p["gridPos"]["w"] <= 24
        if p["type"] != "row":
            assert p["datasource"]["uid"] == "${datasource}"
            for t in p["targets"]:
                assert t["expr"].count("(") == t["expr"].count(")")
                assert "$instance" in t["expr"]  # every panel follows the daemon selector


def test_prometheus_example_keeps_the_instance_label() -> None:
    text = (DEPLOY / "prometheus.yml").read_text()
    jobs = re.findall(r"- job_name: (\S+)", text)
    assert "loader-rt" in jobs
    live = [line.strip() for line in text.splitlines() if not line.lstrip().startswith("#")]
    assert live.count("honor_labels: true") == len(jobs)
    assert re.search(r"targets:\s*\n\s*- \S+:\d+", text)
