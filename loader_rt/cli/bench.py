"""``loader-rt bench scheduler|frame``: timing benchmarks with a same-run baseline."""

from __future__ import annotations

import argparse
import json
from typing import Any

from loader_rt.cli.common import non_negative_float, positive_float


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks: scheduler wake latency, per-frame cost")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    s = bsub.add_parser("scheduler", help="timerfd scheduler vs a plain asyncio.sleep loop")
    s.add_argument("--rate", type=positive_float("--rate"), default=1000.0, help="Hz")
    s.add_argument("--seconds", type=positive_float("--seconds"), default=5.0)
    s.add_argument("--spin-us", type=non_negative_float("--spin-us"), default=0.0,
                   help="busy-wait tail before each deadline")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_scheduler)
    f = bsub.add_parser("frame", help="decode + feel computer + encode + send, per frame")
    f.add_argument("--axes", type=int, choices=(1, 2, 3), default=3)
    f.add_argument("--frames", type=int, default=20_000)
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=_frame)


def _scheduler(args: argparse.Namespace) -> int:
    from loader_rt.runtime.bench import run_scheduler

    r = run_scheduler(args.rate, args.seconds, args.spin_us)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    b = r["baseline_asyncio_sleep"]
    print(f"scheduler at {r['rate_hz']:g} Hz, {r['seconds']:g} s each, spin {r['spin_us']:g} us")
    print(f"  {'':<22}{'p50':>8}{'p99':>8}{'p999':>8}{'max':>9}{'missed':>8}{'cpu %':>7}")
    for name, row in (("timerfd", r), ("asyncio.sleep (base)", b)):
        w = row["wake_latency_us"]
        print(f"  {name:<22}{w['p50']:>8.1f}{w['p99']:>8.1f}{w['p999']:>8.1f}{w['max']:>9.1f}"
              f"{row['missed']:>8}{row['cpu_percent']:>7.1f}")
    print(f"  p99 wake latency {r['p99_improvement']:g}x better than the baseline")
    return 0


def _frame(args: argparse.Namespace) -> int:
    from loader_rt.runtime.bench import bench_frame

    r = bench_frame(args.axes, args.frames)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    f, b = r["frame_us"], r["baseline_bus_only_us"]
    print(f"per-frame path, {r['axes']} axes, {r['frames']} frames (us)")
    print(f"  full frame   p50 {f['p50']:.1f}  p99 {f['p99']:.1f}  max {f['max']:.1f}")
    print(f"  bus-only     p50 {b['p50']:.1f}  p99 {b['p99']:.1f}  max {b['max']:.1f}")
    print(f"  ratio {r['ratio_to_bus_only_p50']:g}x the bus-only floor; "
          f"{r['core_percent_at_1khz_p99']:g} % of a core at 1 kHz (p99)")
    return 0
