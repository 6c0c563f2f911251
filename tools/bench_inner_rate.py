"""How fast the virtual loader's inner servo rate may be on this machine.

    .venv/bin/python tools/bench_inner_rate.py [--profile dms-pitch] [--seconds 2]

Runs whole simulated ``run --sim --input sine:10@1.0`` runs (the feel computer and
the loader in lockstep; a sine keeps the loader integrating inner step by inner
step: no flat input span to take in closed form) with ``loader.inner_rate_hz`` at
each rate, in fresh processes, the baseline rate (the profiles' 10 kHz) alternating
with the others, and prints the multiple of real time of each and its ratio to the
baseline's. A rate whose run falls under 2x real time (the plant has the frame loop's
whole CPU only in this lockstep; as its own process it must also receive, encode and
send) cannot be honoured here: ``loader_rt.config`` refuses
``inner_rate_hz`` above ``MAX_INNER_RATE_HZ``, measured with this script (README,
"Measured figures").
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

_ONE_RUN = """
import asyncio, dataclasses, json, sys, time
import loader_rt.config as config
from loader_rt.config import load_profile
from loader_rt.runtime.daemon import Daemon, RunOptions
rate = float(sys.argv[2])
config.RANGES["loader.inner_rate_hz"] = config.Range(0, 1e7, "Hz", lo_open=True)  # measure beyond the cap
config.MAX_INNER_STEPS_PER_SAMPLE = 10**6
profile = load_profile(sys.argv[1])
profile = profile.replace(loader=dataclasses.replace(profile.loader, inner_rate_hz=rate))
options = RunOptions(sim=True, simulated_clock=True, duration_s=float(sys.argv[3]),
                     pilot="sine:10@1.0")
daemon = Daemon(profile, options, say=lambda text: None)
t0 = time.perf_counter()
summary = asyncio.run(daemon.run())
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "simulated_s": summary["frames"] * profile.period_s}))
"""

BASELINE_HZ = 10_000.0
RATES_HZ = (50_000.0, 100_000.0, 200_000.0, 500_000.0, 1_000_000.0)


def speed(profile: str, rate_hz: float, seconds: float) -> float:
    """Simulated seconds per wall second of one fresh run."""
    out = subprocess.run([sys.executable, "-c", _ONE_RUN, profile, str(rate_hz), str(seconds)],
                         capture_output=True, text=True, check=True)
    run = json.loads(out.stdout)
    return float(run["simulated_s"] / run["wall_s"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="three-axis-1khz")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from loader_rt.config import load_profile

    axes = len(load_profile(args.profile).axes)
    rows = []
    for rate in RATES_HZ:
        base, this = [], []
        for _ in range(args.rounds):
            base.append(speed(args.profile, BASELINE_HZ, args.seconds))
            this.append(speed(args.profile, rate, args.seconds))
        fast, slow = max(base), max(this)  # best of the rounds: least disturbed by others
        # wall per simulated second grows by (rate - baseline) x axes inner steps
        step_us = (1 / slow - 1 / fast) / ((rate - BASELINE_HZ) * axes) * 1e6
        rows.append({"inner_rate_hz": rate, "x_real_time": round(slow, 2),
                     "baseline_x_real_time": round(fast, 2), "ratio": round(slow / fast, 3),
                     "us_per_inner_step": round(step_us, 3)})
        if not args.json:
            r = rows[-1]
            print(f"{args.profile}: inner {rate:>9.0f} Hz  {r['x_real_time']:7.2f}x real time  "
                  f"(10 kHz same run {r['baseline_x_real_time']:.2f}x: ratio {r['ratio']:.3f}); "
                  f"{step_us:.2f} us per inner step", flush=True)
    costs = [r["us_per_inner_step"] for r in rows if r["inner_rate_hz"] >= 100_000]
    limit = 0.5e6 / statistics.median(costs)  # half a CPU second per second: 2x headroom
    if args.json:
        print(json.dumps({"rows": rows, "inner_steps_per_s_at_half_a_cpu": round(limit)}))
    else:
        print(f"median {statistics.median(costs):.2f} us per inner step (rates >= 100 kHz): "
              f"{limit:,.0f} inner steps per second fill half a CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
