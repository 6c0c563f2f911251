"""Soak benchmark: the real-time daemon for a long run, its memory sampled (issue 9).

    python tools/soak.py [--minutes 30] [--profile three-axis-1khz] [--every 10]

Runs ``loader-rt run --sim --clock real`` (the feel computer and the virtual loader on
their own real-time schedulers, 3 axes at 1 kHz by default) as a child process, reads
its resident set size from ``/proc/PID/status`` every ``--every`` seconds, and at the
end prints the RSS growth per hour after the warm-up (least-squares slope over the
samples after ``--warm-up`` seconds) beside the run's own frame counts, overruns and
missed frames from its JSON summary. The target is under 1 MB/hour after warm-up.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def slope_per_hour(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (seconds, kB) in MB per hour."""
    n = len(points)
    if n < 2:
        return float("nan")
    mt = sum(t for t, _ in points) / n
    mr = sum(r for _, r in points) / n
    num = sum((t - mt) * (r - mr) for t, r in points)
    den = sum((t - mt) ** 2 for t, _ in points)
    return num / den * 3600.0 / 1024.0 if den else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--profile", default="three-axis-1khz")
    ap.add_argument("--every", type=float, default=10.0, help="RSS sample period, s")
    ap.add_argument("--warm-up", type=float, default=120.0, help="seconds left out of the fit")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not 0 < args.minutes <= 24 * 60 or not 0.5 <= args.every <= 600:
        ap.error("--minutes must be in (0, 1440] and --every in [0.5, 600]")
    duration = args.minutes * 60.0
    cmd = [sys.executable, "-m", "loader_rt", "run", "--sim", "--clock", "real", "--profile",
           args.profile, "--input", "sine:10@1.0", "--duration", f"{duration:g}", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[float, float]] = []
    t0 = time.monotonic()
    try:
        while proc.poll() is None:
            kb = rss_kb(proc.pid)
            if kb is not None:
                samples.append((time.monotonic() - t0, float(kb)))
            end = time.monotonic() + args.every
            while proc.poll() is None and time.monotonic() < end:
                time.sleep(0.2)  # pacing the sampler, not waiting for a result
        out, err = proc.communicate(timeout=60)
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGTERM)  # the daemon fades out and reports
        out, err = proc.communicate(timeout=60)
    if proc.returncode != 0:
        print(f"soak: the daemon exited {proc.returncode}: {err.strip()[-500:]}", file=sys.stderr)
        return 1
    summary = json.loads(out)
    fit = [(t, r) for t, r in samples if t >= args.warm_up]
    result = {
        "profile": args.profile, "minutes": round((time.monotonic() - t0) / 60, 2),
        "rss_start_mb": round(samples[0][1] / 1024, 1) if samples else None,
        "rss_after_warm_up_mb": round(fit[0][1] / 1024, 1) if fit else None,
        "rss_end_mb": round(samples[-1][1] / 1024, 1) if samples else None,
        "rss_growth_mb_per_hour": round(slope_per_hour(fit), 3),
        "samples": len(samples), "frames": summary["frames"],
        "overruns": summary["overruns"], "missed": summary["missed"],
        "wake_latency_us": summary["wake_latency_us"],
        "events_dropped": summary.get("events_dropped"),
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"soak {result['profile']}: {result['minutes']} min, RSS {result['rss_start_mb']}"
              f" -> {result['rss_after_warm_up_mb']} (after {args.warm_up:g} s) -> "
              f"{result['rss_end_mb']} MB; growth after warm-up "
              f"{result['rss_growth_mb_per_hour']} MB/hour (target < 1)")
        print(f"  frames {result['frames']}  overruns {result['overruns']}  missed "
              f"{result['missed']}  wake p99 {result['wake_latency_us'].get('p99', 0):.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
