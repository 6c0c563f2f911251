"""Prometheus metrics: the endpoint of a running simulated daemon, scraped over real HTTP
on 127.0.0.1 and parsed with prometheus-client's own parser, against the run's summary,
its frame log and the HDR histograms read through hdrh's iterator; the plant's endpoint;
bad ``--metrics`` values and a port in use as one-line errors before anything runs."""

from __future__ import annotations

import asyncio
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from loader_rt.bus import make_frame, open_bus, read_log
from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile
from loader_rt.errors import ConfigError
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis, GradientCommand
from loader_rt.monitor.metrics import COUNTED_VERDICTS
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.dbc_link import RX_UNUSED_KINDS
from loader_rt.runtime.exporter import (
    BUCKETS_S,
    PLANT_RX_ERROR_KINDS,
    RUN_RX_ERROR_KINDS,
    DaemonCollector,
)
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.metrics import BusTally, MetricsAddress, parse_metrics_address
from loader_rt.runtime.timing import LatencyHistogram

Samples = dict[tuple[str, frozenset[tuple[str, str]]], float]


def scrape(url: str, *, deadline_s: float = 20.0) -> Samples:
    """GET ``url`` (retrying while the server is not up yet, until a deadline) and parse it:
    ``{(sample name, labels): value}``."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5.0) as resp:
                text = resp.read().decode()
            break
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > end:
                raise
            time.sleep(0.05)  # a retry interval, never a wait for a result
    out: Samples = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, frozenset(s.labels.items()))] = s.value
    return out


def value(samples: Samples, name: str, **labels: str) -> float:
    return samples[(name, frozenset(labels.items()))]


def series(samples: Samples, name: str) -> dict[frozenset[tuple[str, str]], float]:
    return {lab: v for (n, lab), v in samples.items() if n == name}


# ------------------------------------------------------------------ addresses


@pytest.mark.parametrize(("text", "host", "port"), [
    ("9100", "127.0.0.1", 9100),
    (":9100", "127.0.0.1", 9100),
    ("0.0.0.0:9100", "0.0.0.0", 9100),
    ("localhost:0", "localhost", 0),
    ("[::1]:9101", "::1", 9101),
    (" 127.0.0.2:65535 ", "127.0.0.2", 65535),
], ids=["port", "colon-port", "any", "name-port0", "ipv6", "spaces"])
def test_metrics_addresses(text: str, host: str, port: int) -> None:
    assert parse_metrics_address(text) == MetricsAddress(host, port)


@pytest.mark.parametrize("text", ["", ":", "abc", "127.0.0.1:", "127.0.0.1:65536",
                                  "::1:9100", "[::1]9100", "host name:80", "1.2.3.4:-1",
                                  "1.2.3.4:9100x"],
                         ids=["empty", "colon", "word", "no-port", "too-big", "bare-ipv6",
                              "ipv6-no-colon", "space", "negative", "suffix"])
def test_bad_metrics_addresses_are_one_line_errors(text: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_metrics_address(text)
    assert "--metrics" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("argv", [
    ["run", "--sim", "--metrics", "127.0.0.1:70000"],
    ["run", "--sim", "--metrics", "x:y"],
    ["run", "--sim", "--metrics-name", "a"],
    ["run", "--sim", "--metrics", "9100", "--metrics-name", " "],
    ["run", "--sim", "--metrics-cache-ms", "100"],
    ["run", "--sim", "--metrics", "9100", "--metrics-cache-ms", "-1"],
    ["run", "--sim", "--metrics", "9100", "--metrics-cache-ms", "1e9"],
    ["run", "--sim", "--metrics", "9100", "--metrics-cache-ms", "nan"],
    ["run", "--sim", "--metrics", "9100", "--metrics-cache-ms", "soon"],
    ["plant", "-i", "virtual", "-c", "m-bad", "--duration", "0.1", "--metrics", "nope"],
], ids=["run-port", "run-word", "run-name-alone", "run-blank-name", "run-cache-alone",
        "run-cache-negative", "run-cache-huge", "run-cache-nan", "run-cache-word",
        "plant-word"])
def test_cli_refuses_bad_metrics_arguments_in_one_line(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""  # nothing ran: no summary
    assert len(err.strip().splitlines()) == 1 and "--metrics" in err


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


@pytest.mark.parametrize("command", [
    ["run", "--sim", "--clock", "real", "--duration", "5"],
    ["plant", "-i", "virtual", "-c", "metrics-port-in-use", "--duration", "5"],
], ids=["run", "plant"])
def test_a_port_in_use_is_one_line_before_anything_runs(
        command: list[str], taken_port: int, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*command, "--metrics", f"127.0.0.1:{taken_port}"]) == 2
    out, err = capsys.readouterr()
    assert out == ""  # no summary
    lines = err.strip().splitlines()  # no start-up banner, no "metrics on" line
    assert len(lines) == 1 and "address already in use" in lines[0], err


# ------------------------------------------------------------------ the daemon


def _expected_bucket(hist: LatencyHistogram, le_s: float) -> int:
    """Frames at or below ``le_s`` counted through hdrh's own iterator (an index is in a
    bucket when its lowest equivalent value is at or below the edge)."""
    h = hist._h
    le_ns = round(le_s * 1e9)
    return sum(item.count_at_value_iterated_to for item in h.get_recorded_iterator()
               if h.get_lowest_equivalent_value(item.value_iterated_to) <= le_ns)


def _bits(dlc: int, *, worst: bool) -> int:
    """Classic CAN data frame, 11-bit id, from the frame layout (ISO 11898-1): SOF 1,
    id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8*dlc, CRC 15, CRC delim 1, ACK 2, EOF 7, IFS 3;
    stuffing can hit the 34 + 8*dlc bits from SOF to the CRC, one per 4 after the first."""
    bits = 1 + 11 + 1 + 1 + 1 + 4 + 8 * dlc + 15 + 1 + 2 + 7 + 3
    return bits + ((34 + 8 * dlc - 1) // 4 if worst else 0)


def test_scraped_daemon_metrics_match_its_summary_log_and_histograms(tmp_path: Path) -> None:
    """A real-time simulated three-axis run with a log: scraped mid-run (all axes running),
    a foreign frame injected on the pitch gradient command id, then scraped again after
    the run (from the report hook, the server still up) and compared with the summary."""
    profile = load_profile("three-axis-1khz")
    log = tmp_path / "run.asc"
    said: list[str] = []
    options = RunOptions(sim=True, simulated_clock=False, duration_s=2.0, pilot="step:20",
                         log_path=log, metrics=MetricsAddress("127.0.0.1", 0),
                         metrics_name="cockpit7-test", metrics_cache_s=0.0)
    daemon = Daemon(profile, options, say=said.append)
    got: dict[str, Any] = {}

    def url() -> str:
        line = next(s for s in said if s.startswith("metrics on "))
        return line.removeprefix("metrics on ")

    async def report(summary: dict[str, Any]) -> None:
        # the last scrape before the server closes: the loop serves it while we wait
        got["final"] = await asyncio.to_thread(scrape, url())

    async def inject() -> None:
        deadline = time.monotonic() + 30
        while daemon.loop is None or not daemon.loop.confirmed:
            assert time.monotonic() < deadline, "the daemon never engaged"
            await asyncio.sleep(0.01)
        got["mid"] = await asyncio.to_thread(scrape, url())
        loop = daemon.loop
        bus = open_bus(BusConfig(interface="loader-rt-inproc",
                                 channel=loop.bus.channel_id))  # type: ignore[union-attr]
        try:
            bus.send(make_frame(Codec().frame_id(GradientCommand, Axis.PITCH), bytes(8)))
        finally:
            bus.shutdown()

    async def scenario() -> dict[str, Any]:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(inject())
            run = tg.create_task(daemon.run(report))
        return run.result()

    summary = asyncio.run(scenario())
    inst = {"loader": "cockpit7-test"}
    mid, final = got["mid"], got["final"]
    # the scraper's labels are the scraper's: none from the exporter
    for _name, labels in final:
        assert not {k for k, _ in labels} & {"instance", "job"}, (_name, labels)

    # mid-run: every axis running, one series per phase
    for ax in ("pitch", "roll", "yaw"):
        states = {dict(lab)["loader_rt_axis_phase"]: v
                  for lab, v in series(mid, "loader_rt_axis_phase").items()
                  if dict(lab)["axis"] == ax}
        assert states == {p.value: float(p is Phase.RUNNING) for p in Phase}
    assert 0 < value(mid, "loader_rt_frames_total", **inst) < summary["frames"]

    # after the run: the summary's figures
    assert value(final, "loader_rt_frames_total", **inst) == summary["frames"]
    assert value(final, "loader_rt_frame_overruns_total", **inst) == summary["overruns"]
    assert value(final, "loader_rt_frames_missed_total", **inst) == summary["missed"]
    errors = {dict(lab)["kind"]: v for lab, v in series(final, "loader_rt_rx_errors_total").items()}
    assert {k: v for k, v in errors.items() if v} == summary["rx_errors"]
    assert errors["foreign"] == 1
    # every known kind has its series from the first scrape on, at zero until it happens
    assert set(RUN_RX_ERROR_KINDS) <= set(errors) and errors["crc"] == 0
    assert set(RUN_RX_ERROR_KINDS) <= {dict(lab)["kind"] for lab in
                                       series(mid, "loader_rt_rx_errors_total")}
    unused = {dict(lab)["kind"]: v for lab, v in series(final, "loader_rt_rx_unused_total").items()}
    assert {k: v for k, v in unused.items() if v} == summary["rx_info"]
    assert set(unused) >= {"syncing", "superseded"}
    assert value(final, "loader_rt_events_dropped_total", **inst) == summary["events_dropped"]
    for ax, sup in summary["supervision"].items():
        lab = {**inst, "axis": ax}
        assert value(final, "loader_rt_axis_foreign_frames_total", **lab) == sup["foreign"]
        assert value(final, "loader_rt_axis_stale_states_total", **lab) == sup["stale"]
        assert value(final, "loader_rt_axis_superseded_states_total", **lab) == sup["superseded"]
        assert value(final, "loader_rt_axis_recovery_attempts", **lab) == sup["recovery_attempts"]
        for p in Phase:
            assert value(final, "loader_rt_axis_phase", **lab, loader_rt_axis_phase=p.value) \
                == float(p.value == summary["axes"][ax]["phase"])
    assert summary["supervision"]["pitch"]["foreign"] == 1  # the injection was seen
    assert value(final, "loader_rt_run_info", **inst, profile=profile.name, clock="real",
                 mode=summary["mode"]) == 1.0

    # the histograms: the HDR histograms of the run, bucket by bucket through hdrh
    stats = daemon.scheduler.stats  # type: ignore[union-attr]
    for name, hist in (("loader_rt_frame_wake_latency_seconds", stats.wake_latency),
                       ("loader_rt_frame_compute_seconds", stats.compute)):
        assert value(final, f"{name}_count", **inst) == summary["frames"] == hist.count
        assert value(final, f"{name}_bucket", **inst, le="+Inf") == summary["frames"]
        assert value(final, f"{name}_sum", **inst) == pytest.approx(
            hist._h.get_mean_value() * hist.count * 1e-9, rel=1e-6)
        edges = sorted((float(dict(lab)["le"]), v)
                       for lab, v in series(final, f"{name}_bucket").items())
        assert [e for e, _ in edges[:-1]] == pytest.approx(list(BUCKETS_S))
        for le, n in edges[:-1]:
            assert n == _expected_bucket(hist, le), (name, le)
    w = summary["wake_latency_us"]["p50"] * 1e-6  # the median is inside the bucket range
    assert any(le >= w for le in BUCKETS_S)

    # bus load and log health: the log holds the same frames the tally counted
    frames = list(read_log(log))
    by = Counter(("rx" if m.is_rx else "tx", m.dlc) for m in frames)
    for d in ("rx", "tx"):
        lab = {**inst, "direction": d}
        assert value(final, "loader_rt_bus_frames_total", **lab) == sum(
            n for (dd, _), n in by.items() if dd == d) > 0
        # bytes on the wire: the frames' bits / 8 (Prometheus' base unit)
        assert value(final, "loader_rt_bus_wire_bytes_total", **lab) == sum(
            n * _bits(dlc, worst=False) for (dd, dlc), n in by.items() if dd == d) / 8
        assert value(final, "loader_rt_bus_wire_bytes_worst_case_total", **lab) == sum(
            n * _bits(dlc, worst=True) for (dd, dlc), n in by.items() if dd == d) / 8
    assert value(final, "loader_rt_bus_capacity_bytes_per_second", **inst) \
        == profile.bus.bitrate / 8
    assert value(final, "loader_rt_log_enabled", **inst) == 1.0
    assert value(final, "loader_rt_log_failed", **inst) == 0.0
    assert value(final, "loader_rt_log_frames_written_total", **inst) == len(frames)
    assert value(final, "process_cpu_seconds_total", **inst) > 0  # labelled like the rest
    # the port is released when the run ends
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url(), timeout=2.0)


def test_position_is_nan_and_phase_waiting_before_the_first_state() -> None:
    """Start-up (no loader state yet): the scrape reads the loop's initial objects."""
    profile = load_profile("dms-pitch")
    bus = open_bus(BusConfig(interface="loader-rt-inproc", channel=f"m-nan-{os.getpid()}"))
    try:
        loop = FeelLoop(profile, bus, clock=SimulatedClock())
        col = DaemonCollector("x", loop=lambda: loop, stats=lambda: None, log=lambda: None,
                              tally=BusTally(), bitrate_bps=1e6)
        fams = {f.name: f for f in col.collect()}
        pos = fams["loader_rt_axis_position_meters"].samples[0].value
        assert math.isnan(pos)
        phase = {s.labels["loader_rt_axis_phase"]: s.value
                 for s in fams["loader_rt_axis_phase"].samples}
        assert phase["waiting"] == 1.0 and sum(phase.values()) == 1.0
        # no scheduler yet: the frame counters are there, at zero
        assert [s.value for s in fams["loader_rt_frames"].samples] == [0.0]
        assert {s.labels["kind"] for s in fams["loader_rt_rx_errors"].samples} \
            >= set(RUN_RX_ERROR_KINDS)
        assert fams["loader_rt_log_enabled"].samples[0].value == 0.0
    finally:
        bus.shutdown()


# ------------------------------------------------------------------ the plant


def _read_port(proc: subprocess.Popen[str],
               deadline_s: float) -> tuple[str, list[str], threading.Thread]:
    """The metrics URL from the plant's stderr, read in a thread with a deadline."""
    lines: list[str] = []
    found = threading.Event()
    url: list[str] = []

    def reader() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            m = re.search(r"metrics on (http://\S+)", line)
            if m and not url:
                url.append(m.group(1))
                found.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    assert found.wait(deadline_s), f"no metrics line: {lines}"
    return url[0], lines, thread


def test_plant_metrics_smoke() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "loader_rt", "plant", "--profile", "three-axis-1khz",
         "-i", "virtual", "-c", f"metrics-plant-{os.getpid()}", "--duration", "30",
         "--metrics", "127.0.0.1:0", "--metrics-name", "cockpit2-plant",
         "--metrics-cache-ms", "0"],  # a fresh render per scrape: the first after 10 samples
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reader: threading.Thread | None = None
    try:
        url, _lines, reader = _read_port(proc, 30)
        deadline = time.monotonic() + 20
        while True:  # bounded: until the loader has run some samples
            got = scrape(url)
            samples = value(got, "loader_rt_plant_samples_total", loader="cockpit2-plant")
            if samples > 10 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert samples > 10
        inst = {"loader": "cockpit2-plant"}
        errors = {dict(lab)["kind"] for lab in series(got, "loader_rt_plant_rx_errors_total")}
        assert errors >= set(PLANT_RX_ERROR_KINDS)  # each from zero
        tx = value(got, "loader_rt_plant_bus_frames_total", **inst, direction="tx")
        # one LoaderState per axis every state period (the bus budget: a state every k-th
        # sample; each counter read a moment apart, so within one slot)
        lc = load_profile("three-axis-1khz").loader
        every = round(lc.state_period_s / lc.sample_period_s)
        # states go out on the samples at whole multiples of the state period in time:
        # frames the plant's scheduler missed (a loaded machine) still passed in time
        missed = value(got, "loader_rt_plant_frames_missed_total", **inst)
        assert 3 * (samples // every - 1) <= tx <= 3 * ((samples + missed) // every + 2)
        assert value(got, "loader_rt_plant_frame_wake_latency_seconds_count", **inst) > 0
        for ax in ("pitch", "roll", "yaw"):
            assert value(got, "loader_rt_plant_axis_engaged", **inst, axis=ax) == 0.0  # no FC
        assert any(n.startswith("process_cpu_seconds") for n, _ in got)
        proc.terminate()
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        if reader is not None:
            reader.join(5)
        assert proc.stderr is not None
        proc.stderr.close()


@pytest.mark.timeout(60)
def test_monitor_metrics_serve_its_verdicts(can_remote_server: Any) -> None:
    url_bus = can_remote_server.url
    plant = subprocess.Popen([sys.executable, "-m", "loader_rt", "plant", "-i", "remote", "-c",
                              url_bus, "--duration", "30"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mon = subprocess.Popen([sys.executable, "-m", "loader_rt", "monitor", "-i", "remote", "-c",
                            url_bus, "--duration", "30", "--json", "--metrics", "127.0.0.1:0",
                            "--metrics-name", "rig1"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reader: threading.Thread | None = None
    try:
        url, _lines, reader = _read_port(mon, 30)
        deadline = time.monotonic() + 20
        while True:  # bounded: until the monitor has seen the loader's states
            got = scrape(url)
            rows = series(got, "loader_rt_monitor_message_frames_total")
            seen = next((v for lab, v in rows.items()
                         if ("message", "LoaderState_Pitch") in lab
                         and ("loader", "rig1") in lab), 0.0)
            if seen > 5 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert seen > 5
        assert value(got, "loader_rt_monitor_frames_total", loader="rig1") >= seen
        verdicts = series(got, "loader_rt_monitor_verdicts_total")  # counters, each from 0
        assert {dict(lab)["verdict"] for lab in verdicts} == set(COUNTED_VERDICTS)
        assert value(got, "loader_rt_monitor_verdicts_total", loader="rig1", verdict="e2e") == 0.0
    finally:
        for p in (mon, plant):
            if p.poll() is None:
                p.terminate()
                p.wait(10)
        if reader is not None:
            reader.join(10)
        assert mon.stderr is not None
        mon.stderr.close()


def test_every_rx_kind_the_code_counts_is_exported_from_zero() -> None:
    """The kinds written as literals where the frame loop and the plant count rejected or
    unused frames are all in the lists the exporters initialise at zero (else a kind
    would have no series until it first happens, the "No data" of issue 22)."""
    root = Path(__file__).resolve().parents[1] / "loader_rt"
    sources = {"run": [root / "runtime" / "dbc_link.py"],
               "plant": [root / "plant" / "node.py", root / "plant" / "port.py"]}
    known = {("run", "rx_errors"): set(RUN_RX_ERROR_KINDS),
             ("run", "rx_info"): set(RX_UNUSED_KINDS),
             ("plant", "rx_errors"): set(PLANT_RX_ERROR_KINDS)}
    for who, files in sources.items():
        for counter_name in ("rx_errors", "rx_info"):
            used = {kind for f in files
                    for key in re.findall(rf"\b{counter_name}\[([^\]]+)\]", f.read_text())
                    for kind in re.findall(r'"(\w+)"', key)}
            if (who, counter_name) in known:
                assert used, (who, counter_name)
                assert used <= known[(who, counter_name)], (who, counter_name, used)
            else:
                assert not used, (who, counter_name, used)
