"""Cost of durable logs: loader_rt.bus.LogWriter against python-can's own writer.

    .venv/bin/python tools/bench_logs.py [--seconds 20]

Writes the traffic of a 3-axis 1 kHz run (3 state + 3 command frames per
millisecond, frame-time stamps) to each format twice in the same run: with
python-can's writer as it is (baseline: BLF holds 128 KiB containers, text
files flush when their buffer fills) and with ``LogWriter`` (flush every
50 ms of frame time, so a SIGKILL loses at most about 100 ms). Prints the
mean time per frame of each and their ratio, the median cost of a write that
flushes (what lands on one frame every 50 ms, against the 1 ms period), and the
slowest single write of each (the baseline's is its rare big container).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from loader_rt.bus import DEFAULT_FLUSH_INTERVAL_S, LogWriter

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc", ".asc.gz")
FRAMES_PER_MS = 6


def _traffic(seconds: float) -> list[can.Message]:
    out = []
    for k in range(int(seconds * 1000)):
        for j in range(FRAMES_PER_MS):
            out.append(can.Message(arbitration_id=0x100 + j, data=bytes([k & 0xFF, j] * 4),
                                   is_extended_id=False, timestamp=k * 1e-3, is_rx=j < 3))
    return out


def _run(write: Callable[[can.Message], None], frames: list[can.Message],
         flushed: Callable[[], object] | None = None) -> tuple[float, float, float]:
    """(mean s per frame, slowest write s, median flushing write s)."""
    worst = 0.0
    flushes = []
    mark = flushed() if flushed else None
    t_start = time.perf_counter()
    for msg in frames:
        t0 = time.perf_counter()
        write(msg)
        dt = time.perf_counter() - t0
        worst = max(worst, dt)
        if flushed is not None and flushed() != mark:
            mark = flushed()
            flushes.append(dt)
    mean = (time.perf_counter() - t_start) / len(frames)
    return mean, worst, statistics.median(flushes[1:]) if len(flushes) > 1 else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="frame time to write")
    args = parser.parse_args()
    frames = _traffic(args.seconds)
    print(f"{len(frames)} frames ({args.seconds:g} s of 3 axes at 1 kHz), flush every "
          f"{DEFAULT_FLUSH_INTERVAL_S * 1e3:g} ms")
    print(f"{'format':<9}{'base us/frame':>14}{'durable':>9}{'ratio':>7}"
          f"{'flush write us':>16}{'slowest write base/durable us':>32}")
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in FORMATS:
            plain = can.Logger(str(Path(tmp) / f"base{suffix}"))
            base, base_worst, _ = _run(plain.on_message_received, frames)
            plain.stop()
            durable = LogWriter(Path(tmp) / f"durable{suffix}")
            dur, dur_worst, flush = _run(durable.on_message_received, frames,
                                         lambda w=durable: w._last_flush_s)
            durable.close()
            print(f"{suffix:<9}{base * 1e6:>14.2f}{dur * 1e6:>9.2f}{dur / base:>7.2f}"
                  f"{flush * 1e6:>16.0f}{base_worst * 1e6:>20.0f} / {dur_worst * 1e6:<9.0f}")


if __name__ == "__main__":
    main()
