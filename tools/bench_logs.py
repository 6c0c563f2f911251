"""Cost of durable logs: loader_rt.bus.LogWriter against python-can's own writer.

    .venv/bin/python tools/bench_logs.py [--seconds 20]

Writes the traffic of a 3-axis 1 kHz run (3 state + 3 command frames per
millisecond, frame-time stamps) to each format twice in the same run: with
python-can's writer as it is (baseline: BLF holds 128 KiB containers, text
files flush when their buffer fills) and with ``LogWriter`` (flush every
50 ms of frame time, so a SIGKILL loses at most about 100 ms). Prints the
time per frame of each, their ratio, and the slowest single write (the one
that flushes), to set against the 1 ms frame period.
"""

from __future__ import annotations

import argparse
import tempfile
import time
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


def _run(write, frames: list[can.Message]) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    worst = 0.0
    t_start = time.perf_counter()
    for msg in frames:
        t0 = time.perf_counter()
        write(msg)
        dt = time.perf_counter() - t0
        worst = max(worst, dt)
    return (time.perf_counter() - t_start) / len(frames), worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="frame time to write")
    args = parser.parse_args()
    frames = _traffic(args.seconds)
    print(f"{len(frames)} frames ({args.seconds:g} s of 3 axes at 1 kHz), flush every "
          f"{DEFAULT_FLUSH_INTERVAL_S * 1e3:g} ms")
    print(f"{'format':<9}{'python-can us/frame':>20}{'durable us/frame':>18}{'ratio':>7}"
          f"{'worst write base/durable us':>30}")
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in FORMATS:
            base_path = Path(tmp) / f"base{suffix}"
            plain = can.Logger(str(base_path))
            base, base_worst = _run(plain.on_message_received, frames)
            plain.stop()
            durable = LogWriter(Path(tmp) / f"durable{suffix}")
            dur, dur_worst = _run(durable.on_message_received, frames)
            durable.close()
            print(f"{suffix:<9}{base * 1e6:>20.2f}{dur * 1e6:>18.2f}{dur / base:>7.2f}"
                  f"{base_worst * 1e6:>15.0f} / {dur_worst * 1e6:<12.0f}")


if __name__ == "__main__":
    main()
