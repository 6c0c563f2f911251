"""Whole ``run --sim`` runs of ``dms-pitch-odrive`` on the emulated ODrive (or, with
``--profile dms-pitch-cia402``, on the emulated CiA 402 drive) against the same profile
on the project DBC's virtual loader (the same stick and pilot).

    .venv/bin/python tools/bench_odrive_sim.py [--seconds 3] [--rounds 3] [--profile NAME]

The emulated drive evaluates its cascaded law every control period (8 kHz) and
integrates the stick one period at a time under the torque it holds (the ZOH of the
drive, ``dynamics.advance`` per period); the DBC loader steps its settled law by its
held closed form. Each round runs both, alternated in one process, through the
daemon (simulated clock, a 20 N step); prints the best and median multiple of real
time and the ratio of the bests (how much slower the emulated drive simulates).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import statistics
import sys
import time

from loader_rt.config import load_profile
from loader_rt.runtime.daemon import RunOptions, run


def _run(name: str, protocol: str, seconds: float) -> float:
    """Wall seconds of one simulated run of ``seconds`` (plus its fade-out)."""
    profile = load_profile(name)
    if protocol == "dbc":
        profile = dataclasses.replace(profile, loader=dataclasses.replace(profile.loader,
                                                                          protocol="dbc"))
    options = RunOptions(sim=True, simulated_clock=True, duration_s=seconds, pilot="step:20")
    t0 = time.perf_counter()
    summary = asyncio.run(run(profile, options, say=lambda text: None))
    wall = time.perf_counter() - t0
    if summary["outcome"] != "completed":
        raise SystemExit(f"{protocol}: the run did not complete ({summary['outcome']})")
    return wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", default="dms-pitch-odrive",
                    help="a drive profile (dms-pitch-odrive, dms-pitch-cia402)")
    args = ap.parse_args(argv)
    if not (0 < args.seconds <= 600 and 0 < args.rounds <= 50):
        print("bench_odrive_sim: --seconds in (0, 600], --rounds in 1..50", file=sys.stderr)
        return 2
    profile = load_profile(args.profile)
    drive = profile.loader.protocol
    if drive == "dbc":
        print(f"bench_odrive_sim: profile {args.profile!r} has no drive", file=sys.stderr)
        return 2
    sim_s = args.seconds + profile.fade_out_s
    walls: dict[str, list[float]] = {drive: [], "dbc": []}
    for _ in range(args.rounds):
        for protocol in walls:
            walls[protocol].append(_run(args.profile, protocol, args.seconds))
    for protocol, w in walls.items():
        print(f"{protocol:7s} best {sim_s / min(w):6.2f}x real time, median "
              f"{sim_s / statistics.median(w):6.2f}x ({len(w)} runs of {sim_s:g} s)")
    print(f"emulated {drive} / DBC loader wall time (best): "
          f"{min(walls[drive]) / min(walls['dbc']):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
