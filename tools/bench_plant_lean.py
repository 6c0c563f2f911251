"""Whole simulated runs with the plant's held segments and fast path against its plain code.

    .venv/bin/python tools/bench_plant_lean.py [--seconds 4] [--rounds 5]

The fast path (``VirtualLoader(lean=True)``: held segments, ``run_samples``' one-axis
loop, ``SimWorld(batch=True)``) stays only where a whole run gains by it, against the
plain reference it is tested with bit for bit (``lean=False`` / ``batch=False``,
``tests/test_plant_batch.py``). Each round runs the same lockstep -- the real feel
loop, the real codec, the in-process bus, a 20 N pilot step at 0.5 s -- both ways,
alternated in one process; prints the best and median multiple of real time and the
ratio of the bests.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import statistics
import sys
import time

from loader_rt.bus import open_bus
from loader_rt.config import BusConfig, load_profile
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Step
from loader_rt.runtime.clock import SimulatedClock, SimulatedTicker
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameScheduler
from loader_rt.runtime.sim import Shifted, SimWorld

PROFILES = ("dms-pitch", "f5e-pitch", "three-axis-1khz")
_ids = itertools.count()


def _run(name: str, seconds: float, *, lean: bool) -> float:
    """Wall seconds of one lockstep run of ``seconds`` simulated."""
    profile = load_profile(name)
    cfg = BusConfig(interface="loader-rt-inproc", channel=f"bench-lean-{next(_ids)}",
                    kwargs=(("preserve_timestamps", True),))
    buses = [open_bus(cfg) for _ in range(3)]
    fc_bus, loader_bus, tap = buses
    clock = SimulatedClock()
    pilot = Shifted(Step(20.0), 0.5)
    loader = VirtualLoader(profile, loader_bus, pilot={a.axis: pilot for a in profile.axes},
                           lean=lean)
    world = SimWorld(loader, clock, tap=tap, batch=lean)
    ticker = SimulatedTicker(clock, advance_before=world.advance_before)
    sched = FrameScheduler(profile.period_s, ticker)
    loop = FeelLoop(profile, fc_bus, clock=ticker.clock, stats=sched.stats,
                    after_publish=world.advance_to, wall_clock=clock.now)
    try:
        t0 = time.perf_counter()
        asyncio.run(sched.run(loop.frame, max_frames=round(seconds / profile.period_s),
                              start_delay_s=0.0))
        return time.perf_counter() - t0
    finally:
        for b in buses:
            b.shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--profile", action="append", choices=PROFILES,
                        help="only these profiles (default: all)")
    args = parser.parse_args()
    print(f"lockstep runs of {args.seconds:g} s, 20 N step at 0.5 s, {args.rounds} alternated "
          "rounds (best, median x real time)")
    for name in args.profile or PROFILES:
        speeds: dict[bool, list[float]] = {True: [], False: []}
        for _ in range(args.rounds):
            for lean in (True, False):
                speeds[lean].append(args.seconds / _run(name, args.seconds, lean=lean))
        fast, plain = speeds[True], speeds[False]
        print(f"  {name:18s} fast path {max(fast):6.1f}x ({statistics.median(fast):.1f}x)"
              f"   plain {max(plain):6.1f}x ({statistics.median(plain):.1f}x)"
              f"   ratio {max(fast) / max(plain):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
