"""Simulated-clock speed of this tree against another checkout, alternated.

    git worktree add --detach ../baseline <commit>
    .venv/bin/python tools/bench_sim_ab.py ../baseline [--seconds 5] [--rounds 5]

``loader-rt bench sim`` compares the in-process bus with python-can's ``virtual``
bus in one tree; this compares two trees (a change against the code before it)
on the same scenario: whole simulated ``run --sim --input step:20`` runs of each
built-in profile, the two trees alternating round by round in fresh processes
(``PYTHONPATH`` selects the tree; the same interpreter and libraries), so both see
the same machine load. Prints the best and median multiple of real time of each
and their ratio (best over best).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
PROFILES = ("dms-pitch", "f5e-pitch", "three-axis-1khz")

_ONE_RUN = """
import asyncio, json, sys, time
from loader_rt.config import load_profile
from loader_rt.runtime.daemon import Daemon, RunOptions
profile = load_profile(sys.argv[1])
options = RunOptions(sim=True, simulated_clock=True, duration_s=float(sys.argv[2]),
                     pilot="step:20")
daemon = Daemon(profile, options, say=lambda text: None)
t0 = time.perf_counter()
summary = asyncio.run(daemon.run())
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "simulated_s": summary["frames"] * profile.period_s}))
"""


def _speed(tree: Path, profile: str, seconds: float) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", _ONE_RUN, profile, str(seconds)], env=env,
                         check=True, capture_output=True, text=True, cwd=tree).stdout
    row = json.loads(out.strip().splitlines()[-1])
    return float(row["simulated_s"]) / float(row["wall_s"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("baseline", type=Path, help="the other checkout (a git worktree)")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--profile", action="append", choices=PROFILES,
                        help="only these profiles (default: all)")
    args = parser.parse_args()
    base = args.baseline.resolve()
    if not (base / "loader_rt" / "__init__.py").is_file():
        parser.error(f"{base} is not a loader-rt checkout (no loader_rt/__init__.py)")
    trees = {"this tree": HERE, "baseline": base}
    print(f"simulated clock, run --sim --input step:20, {args.seconds:g} s, "
          f"{args.rounds} alternated rounds (best, median x real time)")
    for profile in args.profile or PROFILES:
        speeds: dict[str, list[float]] = {name: [] for name in trees}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                speeds[name].append(_speed(tree, profile, args.seconds))
        mine, theirs = speeds["this tree"], speeds["baseline"]
        print(f"  {profile:18s} this tree {max(mine):6.1f}x ({statistics.median(mine):.1f}x)"
              f"   baseline {max(theirs):6.1f}x ({statistics.median(theirs):.1f}x)"
              f"   ratio {max(mine) / max(theirs):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
