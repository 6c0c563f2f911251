"""What a SIGKILL costs a log, and whether logging grows the daemon's memory.

    .venv/bin/python tools/log_durability.py [--seconds 60] [--formats .mf4,.blf]

For each format: a real ``loader-rt run --sim --clock real --profile three-axis-1khz
--log FILE`` (3 axes at 1 kHz, ~2.4k frames a second on the log, stamped with the
wall clock) runs for ``--seconds``; its RSS is read from ``/proc`` every 5 s; then
it is SIGKILLed and the log read back (an ``.mf4``'s BLF journal: the run never
closed it). Prints per format the RSS after warm-up (10 s) and at the end, its growth
in kB/s, and the frame time lost: the kill's wall-clock instant less the newest
frame that survived (the README promises at most about 100 ms: two 50 ms flush
intervals). ``.blf`` is the baseline of the memory figure (its writer holds one 50 ms
container at most).
"""

from __future__ import annotations

import argparse
import gzip
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from loader_rt.bus import mf4_journal_path, read_log

FORMATS = (".blf", ".mf4", ".asc", ".log", ".csv", ".trc", ".asc.gz", ".log.gz", ".csv.gz",
           ".trc.gz")


def rss_kb(pid: int) -> int:
    """Resident set size of ``pid`` in kB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def one(fmt: str, seconds: float, folder: Path) -> dict[str, float]:
    """Run, sample RSS, kill, read back."""
    path = folder / f"run{fmt}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "loader_rt", "run", "--sim", "--clock", "real", "--profile",
         "three-axis-1khz", "--duration", "1e6", "--log", str(path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        samples: list[tuple[float, int]] = []
        while (elapsed := time.monotonic() - t0) < seconds:
            time.sleep(min(5.0, seconds - elapsed))
            samples.append((time.monotonic() - t0, rss_kb(proc.pid)))
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    source = mf4_journal_path(path) if fmt == ".mf4" else path
    reading = read_log(source)
    last = max((m.timestamp for m in reading), default=float("nan"))
    if fmt.startswith(".asc"):  # ASC times are relative: add its trigger block's date
        last = _asc_last_absolute(source)
    warm = [(t, r) for t, r in samples if t >= 10.0] or samples
    (ta, ra), (tb, rb) = warm[0], warm[-1]
    return {"rss_warm_kb": ra, "rss_end_kb": rb,
            "growth_kb_per_s": (rb - ra) / (tb - ta) if tb > ta else 0.0,
            "lost_ms": (killed_at - last) * 1e3,
            "cut": reading.cut.reason if reading.cut else "none"}


def _asc_last_absolute(path: Path) -> float:
    """The newest frame of an ASC log in epoch seconds (python-can's reader with
    absolute times: the trigger block's date plus the frame's offset)."""
    opener = gzip.open if path.suffix == ".gz" else open
    last = float("nan")
    with opener(path, "rt") as text:  # type: ignore[operator]
        try:
            for msg in can.ASCReader(text, relative_timestamp=False):
                last = msg.timestamp
        except (EOFError, ValueError):  # the cut end of a killed run
            pass
    return last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--formats", default=",".join(FORMATS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="loader-rt-durability-") as tmp:
        for fmt in args.formats.split(","):
            r = one(fmt, args.seconds, Path(tmp))
            print(f"{fmt:8} RSS {r['rss_warm_kb'] / 1024:6.1f} -> {r['rss_end_kb'] / 1024:6.1f} MB "
                  f"({r['growth_kb_per_s']:+.1f} kB/s over {args.seconds:g} s); SIGKILL lost "
                  f"{r['lost_ms']:.0f} ms; reader: {r['cut']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
