"""Does serving Prometheus metrics move the frame timing? A same-run comparison.

    .venv/bin/python tools/bench_metrics.py [--seconds 10] [--rounds 3] [--scrape-hz 10]

Runs the real-time daemon (``run --sim --clock real``: the feel computer of the
three-axis 1 kHz profile on its timerfd scheduler, the virtual loader beside it in
the same event loop) in three conditions, rotated over ``--rounds`` rounds of
``--seconds`` each: without metrics (``base``); with ``--metrics`` as the daemon
serves it, from its asyncio loop between frames (``loop``); and with the same
collector behind prometheus-client's HTTP server thread (``thread``, the design
not taken). A scraper in *another process* (as Prometheus is) GETs ``/metrics``
every ``1 / --scrape-hz`` s on absolute deadlines during every run -- against a
port nobody serves in the baseline, so all see the same load. The feel computer's
wake-latency and compute-time histograms of each condition are merged over its
rounds; the table prints p50/p99/p99.9/max of each and the ratios to the
baseline, then missed frames, overruns and the scrape response times.

Ratios near 1 (within the round-to-round spread this prints) mean the metrics do
not move the frame timing; a scrape is Python work, so what it can do is delay
the wake of a frame whose timer fires during it (see ``loader_rt.runtime.metrics``):
that would show in p99.9/max and missed frames first.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import subprocess
import sys
from typing import Any

from hdrh.histogram import HdrHistogram

from loader_rt.config import load_profile
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.exporter import DaemonCollector
from loader_rt.runtime.metrics import BusTally, MetricsAddress, serve_metrics

SCRAPER = r"""
import select, socket, sys, time
host, port, hz = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
period, t0, k, times, failed, size, why = 1.0 / hz, time.monotonic(), 0, [], 0, 0, set()
request = f"GET /metrics HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode()
while True:
    k += 1
    wait = t0 + k * period - time.monotonic()
    if wait > 0 and select.select([sys.stdin], [], [], wait)[0]:
        break  # the parent says stop
    t = time.perf_counter()
    try:  # a raw GET: the client's own CPU use stays small (and alike in every condition)
        with socket.create_connection((host, port), timeout=2.0) as c:
            c.sendall(request)
            chunks = []
            while data := c.recv(65536):
                chunks.append(data)
        reply = b"".join(chunks)
        if not reply.startswith(b"HTTP/1.") or b" 200 " not in reply[:16]:
            raise OSError(reply[:40])
        size = len(reply)
        times.append(time.perf_counter() - t)
    except OSError as err:
        failed += 1
        why.add(type(err).__name__)
print(len(times), failed, size, ",".join(sorted(why)) or "-",
      " ".join(f"{x:.6f}" for x in times), flush=True)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _hist() -> HdrHistogram:
    return HdrHistogram(1, 60_000_000_000, 3)


CONDITIONS = ("base", "loop", "thread")
"""``base``: no metrics; ``loop``: ``--metrics`` as the daemon serves it (its asyncio
loop, between frames); ``thread``: the same collector behind prometheus-client's own
HTTP server thread (``serve_metrics``), for comparison."""


def _one(seconds: float, cond: str, scrape_hz: float) -> dict[str, Any]:
    """One real-time run; returns its scheduler's HDR histograms and the scraper's view."""
    port = _free_port()
    profile = load_profile("three-axis-1khz")
    options = RunOptions(sim=True, simulated_clock=False, duration_s=seconds, pilot="step:20",
                         metrics=MetricsAddress("127.0.0.1", port) if cond == "loop" else None,
                         metrics_instance="bench")
    daemon = Daemon(profile, options, say=lambda _text: None)
    server = None
    if cond == "thread":
        collector = DaemonCollector("bench", loop=lambda: daemon.loop,
                                    stats=lambda: daemon.scheduler.stats if daemon.scheduler
                                    else None, log=lambda: None, tally=BusTally(),
                                    bitrate_bps=profile.bus.bitrate)
        server = serve_metrics(MetricsAddress("127.0.0.1", port), [collector])
    scraper = subprocess.Popen(
        [sys.executable, "-c", SCRAPER, "127.0.0.1", str(port), str(scrape_hz)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        summary = asyncio.run(daemon.run())
    finally:
        out, _ = scraper.communicate("stop\n", timeout=30)
        if server is not None:
            server.close()
    n_ok, n_failed, size, why, *times = out.split()
    stats = daemon.scheduler.stats  # type: ignore[union-attr]
    return {"wake": stats.wake_latency._h, "compute": stats.compute._h,
            "frames": summary["frames"], "missed": summary["missed"],
            "overruns": summary["overruns"], "scrapes": int(n_ok), "refused": int(n_failed),
            "bytes": int(size), "why": why, "scrape_s": [float(t) for t in times],
            "p99_wake_us": stats.wake_latency.percentile_us(99)}


def _pcts(h: HdrHistogram) -> dict[str, float]:
    return {"p50": h.get_value_at_percentile(50) / 1e3, "p99": h.get_value_at_percentile(99) / 1e3,
            "p999": h.get_value_at_percentile(99.9) / 1e3, "max": h.get_max_value() / 1e3}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each run")
    ap.add_argument("--rounds", type=int, default=3, help="runs per condition, alternating")
    ap.add_argument("--scrape-hz", type=float, default=10.0, help="scrapes per second")
    args = ap.parse_args()
    if not (0 < args.seconds <= 600 and 1 <= args.rounds <= 20 and 0 < args.scrape_hz <= 1000):
        ap.error("--seconds 0..600, --rounds 1..20, --scrape-hz 0..1000")
    merged = {c: {"wake": _hist(), "compute": _hist()} for c in CONDITIONS}
    rows: dict[str, list[dict[str, Any]]] = {c: [] for c in CONDITIONS}
    for r in range(args.rounds):
        order = CONDITIONS[r % 3:] + CONDITIONS[:r % 3]  # rotate: each goes first once
        for cond in order:
            res = _one(args.seconds, cond, args.scrape_hz)
            rows[cond].append(res)
            merged[cond]["wake"].add(res["wake"])
            merged[cond]["compute"].add(res["compute"])
            print(f"  round {r + 1} {cond:<7} frames {res['frames']:>6}  missed {res['missed']:>4}"
                  f"  overruns {res['overruns']:>3}  wake p99 {res['p99_wake_us']:7.1f} us  "
                  f"scrapes {res['scrapes']} ok / {res['refused']} failed ({res['why']})", flush=True)
    print(f"\nthree-axis-1khz, run --sim --clock real, {args.rounds} x {args.seconds:g} s per "
          f"condition, scraped at {args.scrape_hz:g} Hz from another process (us)")
    print(f"  {'':<24}{'p50':>8}{'p99':>8}{'p99.9':>9}{'max':>9}")
    for what in ("wake", "compute"):
        b = _pcts(merged["base"][what])
        for cond in CONDITIONS:
            p = _pcts(merged[cond][what])
            print(f"  {what + ': ' + cond:<24}{p['p50']:>8.1f}{p['p99']:>8.1f}{p['p999']:>9.1f}"
                  f"{p['max']:>9.1f}")
        for cond in CONDITIONS[1:]:
            m = _pcts(merged[cond][what])
            print(f"  {what + ': ' + cond + '/base':<24}" + "".join(
                f"{m[k] / b[k] if b[k] else float('nan'):>{w}.2f}"
                for k, w in (("p50", 8), ("p99", 8), ("p999", 9), ("max", 9))))
    print("  median over rounds of each round's figure (robust to one bad round):")
    med: dict[str, dict[str, float]] = {}
    for cond in CONDITIONS:
        med[cond] = {f"{w}_{k}": statistics.median(_pcts(r[w])[k] for r in rows[cond])
                     for w in ("wake", "compute") for k in ("p50", "p99")}
        print(f"  {cond:<8}" + "  ".join(f"{k} {v:7.1f}" for k, v in med[cond].items()))
    for cond in CONDITIONS[1:]:
        print(f"  {cond + '/base':<8}" + "  ".join(
            f"{k} {med[cond][k] / med['base'][k]:7.2f}" for k in med[cond]))
    spread = [r["p99_wake_us"] for r in rows["base"]]
    print(f"  baseline wake p99 round to round: {min(spread):.1f}..{max(spread):.1f} us")
    for cond in CONDITIONS:
        n = sum(r["frames"] for r in rows[cond])
        missed = sum(r["missed"] for r in rows[cond])
        over = sum(r["overruns"] for r in rows[cond])
        times = [t for r in rows[cond] for t in r["scrape_s"]]
        line = f"  {cond:<7} frames {n}, missed {missed}, overruns {over}"
        if times:
            q = statistics.quantiles(times, n=100) if len(times) > 1 else [times[0]] * 99
            line += (f"; scrape response median {statistics.median(times) * 1e3:.2f} ms, "
                     f"p99 {q[98] * 1e3:.2f} ms ({len(times)} scrapes, "
                     f"{rows[cond][-1]['bytes']} bytes)")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
