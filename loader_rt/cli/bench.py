"""``loader-rt bench scheduler|frame|sim``: timing benchmarks with a same-run baseline."""

from __future__ import annotations

import argparse
import json
from typing import Any

from loader_rt.cli import SUMMARIES
from loader_rt.cli.common import non_negative_float, positive_float


def register(sub: Any) -> None:
    p = sub.add_parser("bench",
                       help=SUMMARIES["bench"])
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
    m = bsub.add_parser("sim", help="simulated-clock speed of run --sim: in-process vs virtual bus")
    m.add_argument("--profile", action="append", default=None,
                   help="built-in profile (repeatable; default dms-pitch, f5e-pitch, "
                        "three-axis-1khz)")
    m.add_argument("--seconds", type=positive_float("--seconds"), default=5.0,
                   help="simulated run length (the fade-out adds 0.5 s)")
    m.add_argument("--rounds", type=int, default=3, help="runs per profile and bus")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_sim)


def _scheduler(args: argparse.Namespace) -> int:
    from loader_rt.testing.bench import check_scheduler_args, run_scheduler

    check_scheduler_args(args.rate, args.seconds)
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
    from loader_rt.testing.bench import bench_frame

    r = bench_frame(args.axes, args.frames)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"per-frame path, {r['axes']} axes, {r['frames']} frames on each bus (us)")
    print(f"  {'':<28}{'p50':>8}{'p99':>8}{'max':>9}")
    for name, row in (("in-process bus", r), ("virtual bus", r["virtual"])):
        f, b = row["frame_us"], row["baseline_bus_only_us"]
        print(f"  {name + ': full frame':<28}{f['p50']:>8.1f}{f['p99']:>8.1f}{f['max']:>9.1f}")
        print(f"  {name + ': bus only':<28}{b['p50']:>8.1f}{b['p99']:>8.1f}{b['max']:>9.1f}")
    print(f"  in-process: {r['ratio_to_bus_only_p50']:g}x its bus-only floor, "
          f"{r['core_percent_at_1khz_p99']:g} % of a core at 1 kHz (p99); "
          f"the virtual bus's full frame is {r['virtual_over_inproc_p50']:g}x slower (p50)")
    return 0


def _sim(args: argparse.Namespace) -> int:
    from loader_rt.testing.bench import SIM_PROFILES, bench_sim

    r = bench_sim(tuple(args.profile or SIM_PROFILES), args.seconds, args.rounds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"simulated clock, run --sim --input step:20, {r['seconds']:g} s (+ fade-out), "
          f"best of {r['rounds']} (median)")
    print(f"  {'profile':<18}{'in-process bus':>22}{'virtual bus':>22}{'ratio':>8}")
    for name, row in r["profiles"].items():
        cells = []
        for bus in ("loader-rt-inproc", "virtual"):
            c = row[bus]
            cells.append(f"{c['x_real_time']:.0f}x ({c['x_real_time_median']:.0f}x) "
                         f"{c['us_per_loader_sample']:.0f}us")
        print(f"  {name:<18}{cells[0]:>22}{cells[1]:>22}{row['inproc_over_virtual']:>7.2f}x")
    print("  (multiple of real time; us = wall time per loader sample, everything included)")
    return 0
