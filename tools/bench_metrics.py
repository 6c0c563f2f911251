"""Does serving Prometheus metrics move the frame timing? Scraped and idle frames
compared, side by side.

    .venv/bin/python tools/bench_metrics.py [--compare runs] [--rounds 3] [--seconds 20]
        [--scrape-hz 100] [--kinds loop,loop-uncached,thread]
    .venv/bin/python tools/bench_metrics.py --compare windows [--window 1] ...

Runs the real-time daemon (``run --sim --clock real``: the feel computer of the
three-axis 1 kHz profile on its timerfd scheduler, the virtual loader beside it in
the same event loop) with its metrics server, per server design:

- ``loop``: ``--metrics`` as the daemon serves it: rendered at most once a second
  (``--metrics-cache-ms`` 1000) in its asyncio loop right after frames
  (``loader_rt.runtime.metrics.FramePace``), every scrape answered from the cache;
- ``loop-uncached``: the same with ``--metrics-cache-ms 0`` (a render per scrape: what
  the daemon did before the cache);
- ``thread``: the same collector behind prometheus-client's HTTP server thread
  (``serve_metrics``, with its 1 s cache of the families), the design not taken.

A scraper in *another process* (as Prometheus is; raw-socket GETs on one kept-alive
connection, as Prometheus scrapes, so its own CPU use is small) scrapes at
``--scrape-hz``. ``--compare runs`` (the default): each
round runs every design twice, alternately scraped for the whole run and not
scraped at all (the server listening), and compares the two runs' frames after
engagement (the issue's acceptance: the wake p99 of a run scraped at 100 Hz within
1.10x of an unscraped run). ``--compare windows``: one run per design, scraped during
every other ``--window`` and silent in between, the scraped windows against the
silent ones *of the same run*. A task in the daemon's loop snapshots the scheduler's
HDR counts and counters at every window boundary, so each window has its own
wake-latency and compute-time histogram, missed frames and overruns. The idle frames
still have the server listening and the frame path's bus tally counting: its cost
is printed separately, per frame, against the frame's compute time.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import subprocess
import sys
import time
import timeit
from typing import Any

import numpy as np

from loader_rt.config import load_profile
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.exporter import DaemonCollector, _layout
from loader_rt.runtime.metrics import DEFAULT_CACHE_S, BusTally, MetricsAddress, serve_metrics
from loader_rt.runtime.timing import LatencyHistogram

SCRAPER = r"""
import select, socket, sys, time
host, port, hz, t0, window = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), \
    float(sys.argv[4]), float(sys.argv[5])
request = f"GET /metrics HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()
times, failed, size, why = [], 0, 0, set()
conn = None  # kept alive between scrapes, as Prometheus' scraper does

def due():  # the next scrape instant: inside a scraped window, clear of its edges
    now = time.monotonic()
    k = max(0, int((now - t0) // window))
    while True:
        start = t0 + k * window
        if k % 2 == 0:
            j = max(0, int((now - start - 0.05) * hz) + 1)
            t = start + 0.05 + j / hz
            if t < start + window - 0.1:
                return t
        k += 1

def scrape(c):
    c.sendall(request)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = c.recv(65536)
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    if b" 200 " not in head[:16]:
        raise OSError(head[:40])
    length = int(next(h.split(b":")[1] for h in head.split(b"\r\n")
                      if h.lower().startswith(b"content-length:")))
    while len(body) < length:
        chunk = c.recv(65536)
        if not chunk:
            raise ConnectionError("closed")
        body += chunk
    return len(head) + 4 + len(body)

while True:
    wait = due() - time.monotonic()
    if wait > 0 and select.select([sys.stdin], [], [], wait)[0]:
        break  # the parent says stop
    t = time.perf_counter()
    try:
        if conn is None:
            conn = socket.create_connection((host, port), timeout=2.0)
        size = scrape(conn)
        times.append(time.perf_counter() - t)
    except OSError as err:
        failed += 1
        why.add(type(err).__name__)
        if conn is not None:
            conn.close()
        conn = None
print(len(times), failed, size, ",".join(sorted(why)) or "-",
      " ".join(f"{x:.6f}" for x in times), flush=True)
"""

SILENT = r"""
import sys
sys.stdin.readline()  # the same process beside the run, never a request
print(0, 0, 0, "-", flush=True)
"""

SETTLE_S = 1.5
"""Windows start after engagement (fade-in) and end before the fade-out."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _counts(hist: LatencyHistogram) -> np.ndarray:
    h = hist._h
    return np.frombuffer(h.counts, dtype=_layout(h).dtype).astype(np.int64)


def _pct(counts: np.ndarray, value_s: np.ndarray, q: float) -> float:
    """The ``q`` quantile (0..1) of a count array, in microseconds."""
    cum = np.cumsum(counts)
    if not cum[-1]:
        return float("nan")
    return float(value_s[int(np.searchsorted(cum, q * cum[-1]))]) * 1e6


KINDS = ("loop", "loop-uncached", "thread")


def _run(kind: str, seconds: float, scrape_hz: float, window_s: float, *,
         scraped: bool = True) -> dict[str, Any]:
    """One run; with ``window_s`` the whole span after settling is one window (scraped
    or not, by ``scraped``), else windows alternate scraped / silent."""
    port = _free_port()
    profile = load_profile("three-axis-1khz")
    in_loop = kind.startswith("loop")
    options = RunOptions(sim=True, simulated_clock=False, duration_s=seconds, pilot="step:20",
                         metrics=MetricsAddress("127.0.0.1", port) if in_loop else None,
                         metrics_name="bench",
                         metrics_cache_s=0.0 if kind == "loop-uncached" else DEFAULT_CACHE_S)
    daemon = Daemon(profile, options, say=lambda _text: None)
    server = None
    if kind == "thread":
        collector = DaemonCollector(
            "bench", loop=lambda: daemon.loop, log=lambda: None, tally=BusTally(),
            stats=lambda: daemon.scheduler.stats if daemon.scheduler else None,
            bitrate_bps=profile.bus.bitrate)
        server = serve_metrics(MetricsAddress("127.0.0.1", port), [collector])
    t_start = time.monotonic()
    t0 = t_start + SETTLE_S
    n_windows = max(1, int((seconds - SETTLE_S) // window_s))
    scraper = subprocess.Popen(
        [sys.executable, "-c", SCRAPER if scraped else SILENT, "127.0.0.1", str(port),
         str(scrape_hz), repr(t0), repr(window_s)], stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, text=True)
    value_s = _layout(LatencyHistogram()._h).value_s
    acc = {w: {"wake": np.zeros(len(value_s), np.int64), "compute": np.zeros(len(value_s),
                                                                             np.int64),
               "frames": 0, "missed": 0, "overruns": 0, "windows": 0} for w in ("on", "off")}

    def snapshot() -> tuple[np.ndarray, np.ndarray, int, int, int]:
        st = daemon.scheduler.stats  # type: ignore[union-attr]
        return _counts(st.wake_latency), _counts(st.compute), st.frames, st.missed, st.overruns

    async def sampler() -> None:
        while daemon.scheduler is None:
            await asyncio.sleep(0.01)
        await asyncio.sleep(max(0.0, t0 - time.monotonic()))
        prev = snapshot()
        for k in range(n_windows):
            await asyncio.sleep(max(0.0, t0 + (k + 1) * window_s - time.monotonic()))
            cur = snapshot()
            a = acc["on" if k % 2 == 0 else "off"]
            a["wake"] += cur[0] - prev[0]
            a["compute"] += cur[1] - prev[1]
            a["frames"] += cur[2] - prev[2]
            a["missed"] += cur[3] - prev[3]
            a["overruns"] += cur[4] - prev[4]
            a["windows"] += 1
            prev = cur

    async def main() -> dict[str, Any]:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(sampler())
            run = tg.create_task(daemon.run())
        return run.result()

    try:
        asyncio.run(main())
    finally:
        out, _ = scraper.communicate("stop\n", timeout=30)
        if server is not None:
            server.close()
    n_ok, n_failed, size, why, *times = out.split()
    res: dict[str, Any] = {"kind": kind, "scrapes": int(n_ok), "failed": int(n_failed),
                           "why": why, "bytes": int(size), "scrape_s": [float(t) for t in times]}
    for w, a in acc.items():
        res[w] = {"frames": a["frames"], "missed": a["missed"], "overruns": a["overruns"],
                  "windows": a["windows"],
                  **{f"{what}_{name}": _pct(a[what], value_s, q)
                     for what in ("wake", "compute")
                     for name, q in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999))}}
    return res


def _tally_cost_us() -> float:
    """One BusTally call (what the frame path does per frame sent or received)."""
    tally, data = BusTally(), bytes(8)
    n = 200_000
    return min(timeit.repeat(lambda: tally(0x100, data, 0.0, False), number=n, repeat=5)) / n * 1e6


COLS = ("wake_p50", "wake_p99", "wake_p999", "compute_p50", "compute_p99", "compute_p999")


def _row(label: str, row: dict[str, Any]) -> str:
    return (f"  {label:<22}" + "".join(f"{row[c]:>13.1f}" for c in COLS)
            + f"{row['missed']:>8}{row['overruns']:>9}")


def _scrapes(r: dict[str, Any], seconds: float) -> str:
    t = r["scrape_s"]
    if not t:
        return "no scrape answered"
    return (f"{len(t)} scrapes ({len(t) / seconds:.0f}/s; {r['failed']} failed: {r['why']}), "
            f"response median {statistics.median(t) * 1e3:.2f} ms, max {max(t) * 1e3:.2f} ms, "
            f"{r['bytes']} bytes")


def _compare_windows(kinds: list[str], args: argparse.Namespace) -> list[dict[str, Any]]:
    print(f"three-axis-1khz, run --sim --clock real, {args.seconds:g} s per design; scraped "
          f"at {args.scrape_hz:g} Hz from another process in every other {args.window:g} s "
          "window (us)")
    print(f"  {'':<22}" + "".join(f"{c:>13}" for c in COLS) + f"{'missed':>8}{'overruns':>9}")
    results = []
    for kind in kinds:
        r = _run(kind, args.seconds, args.scrape_hz, args.window)
        results.append(r)
        for w, label in (("off", "silent"), ("on", "scraped")):
            print(_row(f"{kind} {label}", r[w]))
        print(f"  {kind + ' ratio':<22}" + "".join(
            f"{r['on'][c] / r['off'][c]:>13.2f}" for c in COLS))
        print(f"  {'':<22}{r['on']['windows']} + {r['off']['windows']} windows, "
              f"{r['on']['frames']} + {r['off']['frames']} frames; "
              f"{_scrapes(r, args.seconds / 2)}", flush=True)
    return [r["off"] for r in results]


def _compare_runs(kinds: list[str], args: argparse.Namespace) -> list[dict[str, Any]]:
    span = args.seconds - SETTLE_S - 1.0  # engaged, before the fade-out
    print(f"three-axis-1khz, run --sim --clock real, {args.seconds:g} s runs ({span:g} s "
          f"compared after engagement); per design and round an unscraped run and a run "
          f"scraped at {args.scrape_hz:g} Hz from another process, alternately (us)")
    print(f"  {'':<22}" + "".join(f"{c:>13}" for c in COLS) + f"{'missed':>8}{'overruns':>9}")
    ratios: dict[str, list[float]] = {k: [] for k in kinds}
    idle = []
    for rnd in range(args.rounds):
        for kind in kinds:
            order = (False, True) if rnd % 2 == 0 else (True, False)
            runs = {scraped: _run(kind, args.seconds, args.scrape_hz, span, scraped=scraped)
                    for scraped in order}
            off, on = runs[False]["on"], runs[True]["on"]  # the single window of each run
            idle.append(off)
            print(_row(f"{kind} r{rnd + 1} unscraped", off))
            print(_row(f"{kind} r{rnd + 1} scraped", on))
            ratio = on["wake_p99"] / off["wake_p99"]
            ratios[kind].append(ratio)
            print(f"  {'':<22}wake p99 ratio {ratio:.2f}; {_scrapes(runs[True], span)}",
                  flush=True)
    for kind, rs in ratios.items():
        print(f"  {kind}: wake p99 scraped / unscraped, median of {len(rs)} rounds "
              f"{statistics.median(rs):.2f} (each: {', '.join(f'{r:.2f}' for r in rs)})")
    return idle


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare", choices=("runs", "windows"), default="runs",
                    help="scraped runs beside unscraped ones, or windows of one run")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each run")
    ap.add_argument("--rounds", type=int, default=3, help="--compare runs: rounds")
    ap.add_argument("--scrape-hz", type=float, default=100.0, help="scrapes per second")
    ap.add_argument("--window", type=float, default=1.0, help="scraped/silent window, s")
    ap.add_argument("--kinds", default="loop,loop-uncached", help="server designs to run")
    args = ap.parse_args()
    kinds = [k for k in args.kinds.split(",") if k]
    if not (SETTLE_S + 2 * args.window + 1 <= args.seconds <= 3600
            and 0 < args.scrape_hz <= 200 and 0.5 <= args.window <= 60
            and 1 <= args.rounds <= 20 and set(kinds) <= set(KINDS) and kinds):
        ap.error("--seconds >= 2.5 + 2 windows (<= 3600), --scrape-hz 0..200, --window "
                 f"0.5..60, --rounds 1..20, --kinds of {','.join(KINDS)}")
    idle = (_compare_runs if args.compare == "runs" else _compare_windows)(kinds, args)
    cost = _tally_cost_us()
    per_frame = 11  # a three-axis gradient frame: ~8 frames sent, 3 received
    compute = statistics.median(r["compute_p50"] for r in idle)
    print(f"  bus tally on the frame path: {cost:.3f} us per frame sent or received, "
          f"~{cost * per_frame:.1f} us per frame = {cost * per_frame / compute * 100:.2f} % of "
          f"the frame's p50 compute time ({compute:.0f} us)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
