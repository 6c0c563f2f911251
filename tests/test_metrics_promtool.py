"""Prometheus' own tool against our files and exporters: ``promtool check metrics`` on a
real scrape of every exporter (``run`` with a flight model, ``plant``, ``monitor``: real
processes, real HTTP on 127.0.0.1), ``promtool check rules`` and ``promtool test rules``
on the alert rules, ``promtool check config`` on the scrape example, and every metric
the rules query is one the exporters serve.

promtool comes from Debian's ``prometheus`` package (``.ci/run`` installs it); without it
these tests skip, saying so.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import remote_server_process
from prometheus_client.parser import text_string_to_metric_families

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
PROMTOOL = shutil.which("promtool")
pytestmark = pytest.mark.skipif(
    PROMTOOL is None, reason="promtool not installed (Debian package prometheus; .ci/run "
    "installs it: apt-get install --no-install-recommends prometheus)")
LOADER_RT = [sys.executable, "-m", "loader_rt"]


def promtool(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    assert PROMTOOL is not None
    return subprocess.run([PROMTOOL, *args], input=stdin, capture_output=True, text=True,
                          timeout=60, check=False)


class Exporter:
    """A loader-rt process serving ``--metrics 127.0.0.1:0``; its URL read from stderr."""

    def __init__(self, *argv: str) -> None:
        self.proc = subprocess.Popen([*LOADER_RT, *argv, "--metrics", "127.0.0.1:0",
                                      "--metrics-cache-ms", "0"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        self._url: list[str] = []
        self._found = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            m = re.search(r"metrics on (http://\S+)", line)
            if m and not self._url:
                self._url.append(m.group(1))
                self._found.set()

    def scrape_until(self, needle: str, deadline_s: float = 30.0) -> str:
        """The exposition text, scraped until it holds ``needle`` (bounded)."""
        assert self._found.wait(deadline_s), f"no metrics line: {self.lines}"
        end = time.monotonic() + deadline_s
        while True:
            try:
                with urllib.request.urlopen(self._url[0], timeout=5.0) as resp:
                    text = resp.read().decode()
                if needle in text:
                    return text
            except (urllib.error.URLError, ConnectionError):
                pass
            assert time.monotonic() < end, f"{needle!r} never served: {self.lines}"
            time.sleep(0.05)  # a retry interval, never a wait for a result

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(10)
        assert self.proc.stderr is not None
        self.proc.stderr.close()


@pytest.fixture(scope="module")
def expositions() -> Iterator[dict[str, str]]:
    """A real scrape of each exporter: the daemon engaged with a flight model (every
    family it has), the plant under its commands, the monitor watching them."""
    out: dict[str, str] = {}
    with remote_server_process() as server:
        channel = ["-i", "remote", "-c", server.url]
        run = Exporter("run", "--sim", "--clock", "real", "--aircraft", "T38", "--duration",
                       "30")
        plant = Exporter("plant", *channel, "--duration", "30")
        monitor = Exporter("monitor", *channel, "--duration", "30", "--json")
        try:
            out["run"] = run.scrape_until('loader_rt_axis_phase="running"} 1.0')
            out["plant"] = plant.scrape_until('loader_rt_plant_samples_total{loader=')
            out["monitor"] = monitor.scrape_until('message="LoaderState_Pitch"')
            yield out
        finally:
            for e in (run, plant, monitor):
                e.stop()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("exporter", ["run", "plant", "monitor"])
def test_promtool_check_metrics_is_clean(expositions: dict[str, str], exporter: str) -> None:
    done = promtool("check", "metrics", stdin=expositions[exporter])
    assert done.returncode == 0 and done.stdout == "" and done.stderr == "", \
        done.stdout + done.stderr
    # the scraper's labels are the scraper's
    for fam in text_string_to_metric_families(expositions[exporter]):
        for s in fam.samples:
            assert "instance" not in s.labels and "job" not in s.labels, s
            assert s.labels.get("loader"), s  # every series names its exporter


def test_promtool_check_rules_and_the_rule_unit_tests() -> None:
    rules = DEPLOY / "loader-rt-alerts.yml"
    done = promtool("check", "rules", str(rules))
    assert done.returncode == 0 and "SUCCESS: 8 rules found" in done.stdout, done.stdout
    tested = promtool("test", "rules", str(DEPLOY / "loader-rt-alerts.test.yml"))
    assert tested.returncode == 0 and "SUCCESS" in tested.stdout, tested.stdout + tested.stderr
    # every alert has a test that fires it
    names = set(re.findall(r"^\s+- alert: (\w+)$", rules.read_text(), flags=re.M))
    fired = set(re.findall(r"alertname: (\w+)",
                           (DEPLOY / "loader-rt-alerts.test.yml").read_text()))
    assert names == fired and len(names) == 8


def test_promtool_check_config_of_the_scrape_example() -> None:
    done = promtool("check", "config", str(DEPLOY / "prometheus.yml"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 rule files found" in done.stdout


@pytest.mark.timeout(120)
def test_every_metric_the_rules_query_is_exported(expositions: dict[str, str]) -> None:
    served: set[str] = set()
    for text in expositions.values():
        for fam in text_string_to_metric_families(text):
            served.add(fam.name)  # a family served empty (the link's, without a link) too
            served.update(s.name for s in fam.samples)
    used = set(re.findall(r"\b(loader_rt_[a-z0-9_]+)\b",
                          (DEPLOY / "loader-rt-alerts.yml").read_text()))
    used.discard("loader_rt_axis_phase")  # also a label name; the metric is checked below
    assert used, "the rules query nothing"
    assert used <= served, f"not exported: {sorted(used - served)}"
    assert "loader_rt_axis_phase" in served


def test_every_dashboard_query_is_valid_promql(tmp_path: Path) -> None:
    """promtool parses each Grafana query (its variables given concrete values) as the
    expression of a recording rule: a syntax error in a panel fails here, not on a wall."""
    import json

    dash = json.loads((DEPLOY / "grafana" / "loader-rt.json").read_text())
    exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
    assert len(exprs) > 30
    concrete = {"$loader": "cockpit1-pitchrollyaw", "$axis": "pitch",
                "$__rate_interval": "1m"}
    lines = ["groups:", "  - name: dashboard", "    rules:"]
    for i, expr in enumerate(exprs):
        for var, value in concrete.items():
            expr = expr.replace(var, value)
        assert "$" not in expr, expr
        lines += [f"      - record: dashboard:query{i}", f"        expr: {json.dumps(expr)}"]
    rules = tmp_path / "dashboard-rules.yml"
    rules.write_text("\n".join(lines) + "\n")
    done = promtool("check", "rules", str(rules))
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"SUCCESS: {len(exprs)} rules found" in done.stdout
