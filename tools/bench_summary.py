"""What the end-of-run summary costs: wall time and memory of ``loader_rt.runtime.report.run_report``
for a long three-axis run, against the frame loop of the same run.

    .venv/bin/python tools/bench_summary.py [--seconds 10] [--profile three-axis-1khz]

Prints the summary's wall time beside the run's (the same-run baseline), the peak memory the summary
allocates (tracemalloc, the summary call alone) and the process's peak RSS
after the run (the traces it keeps are part of that).
"""

from __future__ import annotations

import argparse
import asyncio
import resource
import sys
import time
import tracemalloc

from loader_rt.config import load_profile
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.report import run_report


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--profile", default="three-axis-1khz")
    args = parser.parse_args()
    profile = load_profile(args.profile)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=args.seconds, pilot="step:20")
    daemon = Daemon(profile, options, say=lambda text: None)
    t0 = time.perf_counter()
    result = asyncio.run(daemon.run())
    run_s = time.perf_counter() - t0
    assert daemon.record is not None
    t0 = time.perf_counter()
    run_report(daemon.record)
    measured = {"wall_s": time.perf_counter() - t0}
    tracemalloc.start()  # again, for its memory (tracemalloc slows it down)
    run_report(daemon.record)
    measured["peak_bytes"] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{args.profile}, {args.seconds:g} s simulated, {result['frames']} frames, "
          f"{len(result['axes'])} axes")
    print(f"  summary {measured['wall_s'] * 1e3:.1f} ms of wall time; the whole run "
          f"{run_s:.3f} s")
    print(f"  summary peak allocation {measured['peak_bytes'] / 1e6:.2f} MB; "
          f"process peak RSS {rss_mb:.0f} MB")
    for name, a in result["axes"].items():
        print(f"  {name}: {a.get('response')} omega_n {a.get('omega_n')} zeta {a.get('zeta')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
