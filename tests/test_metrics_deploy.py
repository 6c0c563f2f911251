"""The facility files: every metric the Grafana dashboard queries is one the daemon, the
plant or the monitor exports (names taken from real expositions), the dashboard is
well-formed for import with Grafana's own unit ids, and the Prometheus example scrapes
every exporter without honor_labels (the exporters set no instance/job label)."""

from __future__ import annotations

import asyncio
import json
import os
import re
import threading
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.exposition import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from loader_rt.bus import open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.monitor.analyzer import Analyzer
from loader_rt.monitor.metrics import MonitorCollector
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
        analyzer = Analyzer()
        arb_id, data = Codec().encode(daemon_state())
        analyzer.feed(arb_id, data, 0.0)
        monitor = MonitorCollector(analyzer, "x", threading.Lock())
        return _names(run, plant, monitor, *_extra_collectors(True, "x"))
    finally:
        bus.shutdown()


def daemon_state() -> LoaderState:
    return LoaderState(Axis.PITCH, 0.0, 0.0, 0.0, engaged=False, mode=CommandMode.LEGACY,
                       fault=False, watchdog_latched=False)


def _exprs(panels: list[dict[str, Any]]) -> list[str]:
    return [t["expr"] for p in panels for t in p.get("targets", [])]


def test_every_dashboard_query_names_an_exported_metric(exported: set[str]) -> None:
    dash = json.loads(DASHBOARD.read_text())
    used = {m for e in _exprs(dash["panels"])
            for m in re.findall(r"\b((?:loader_rt|process)_[a-z0-9_]+)\b", e)}
    assert used, "the dashboard queries nothing"
    assert used <= exported, f"not exported: {sorted(used - exported)}"
    assert any(m.startswith("loader_rt_monitor_") for m in used)  # the monitor is on it
    assert any(m.startswith("loader_rt_plant_") for m in used)
    for var in dash["templating"]["list"]:
        for m in re.findall(r"\b(loader_rt_[a-z0-9_]+)\b", json.dumps(var.get("query", ""))):
            assert m in exported


def test_dashboard_is_importable() -> None:
    dash = json.loads(DASHBOARD.read_text())
    assert dash["uid"] == "loader-rt" and dash["schemaVersion"] >= 36
    ids = [p["id"] for p in dash["panels"]]
    assert len(ids) == len(set(ids))
    names = {v["name"] for v in dash["templating"]["list"]}
    assert {"datasource", "loader", "axis"} <= names and "instance" not in names
    up_panels = 0
    for p in dash["panels"]:
        assert {"h", "w", "x", "y"} <= set(p["gridPos"]) and p["gridPos"]["x"] + p["gridPos"]["w"] <= 24
        if p["type"] != "row":
            assert p["datasource"]["uid"] == "${datasource}"
            field = p.get("fieldConfig", {})
            unit = field.get("defaults", {}).get("unit")
            assert unit is None or unit in GRAFANA_UNITS, (p["title"], unit)
            for o in field.get("overrides", []):
                for prop in o["properties"]:
                    assert prop["id"] != "unit" or prop["value"] in GRAFANA_UNITS
            for t in p["targets"]:
                assert t["expr"].count("(") == t["expr"].count(")")
                if t["expr"].startswith("up{"):  # the scraper's series: its labels only
                    up_panels += 1
                    continue
                assert "$loader" in t["expr"]  # every panel follows the loader selector
                assert "instance" not in t["expr"] + t.get("legendFormat", "")
    assert up_panels == 1  # a daemon that is down shows


def test_prometheus_example_leaves_instance_and_job_to_the_scraper() -> None:
    text = (DEPLOY / "prometheus.yml").read_text()
    jobs = re.findall(r"- job_name: (\S+)", text)
    assert {"loader-rt", "loader-rt-plant", "loader-rt-monitor"} <= set(jobs)
    live = [line.strip() for line in text.splitlines() if not line.lstrip().startswith("#")]
    assert not any("honor_labels" in line for line in live)
    config = "\n".join(live)
    targets = re.findall(r"- targets: \[(\S+:\d+)\]\nlabels: \{cockpit: ", config)
    assert len(targets) == config.count("- targets: [") >= len(jobs)  # each names its cockpit
    assert "rule_files:" in text and "loader-rt-alerts.yml" in text


GRAFANA_UNITS = {"short", "none", "s", "percentunit", "forceN", "lengthm", "bytes"}
"""Grafana unit ids the dashboard uses (Grafana's valueFormats: forceN "Newton (N)",
lengthm "meter (m)"; "N" and "m" are not ids and show as a raw suffix)."""
