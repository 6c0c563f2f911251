"""Start-up cost of the ``loader-rt`` command, hyperfine-style.

    .venv/bin/python tools/bench_startup.py [--runs 15]

Runs each command ``--runs`` times (interleaved, so all see the same machine
load) and prints min / median / max wall time of the whole process, beside two
same-run baselines: a bare interpreter, and one that only imports what any
simulated run needs (numpy, python-can, cantools, asyncio) -- the floor the CLI
cannot go below without changing those libraries. After one warm-up run of each,
from cached bytecode as an installed package starts (``--no-bytecode`` keeps a
``PYTHONDONTWRITEBYTECODE`` of the environment: every process then compiles the
package from source, about 0.1 s more). ``python -X importtime``
shows where the rest goes, e.g.::

    .venv/bin/python -X importtime -m loader_rt run --sim 2>&1 >/dev/null | sort -t'|' -k2 -n
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

PY = sys.executable
COMMANDS: dict[str, list[str]] = {
    "python -c pass (baseline)": [PY, "-c", "pass"],
    "import numpy, can, cantools, asyncio (floor)": [
        PY, "-c", "import numpy, can, cantools, asyncio"],
    "loader-rt --help": [PY, "-m", "loader_rt", "--help"],
    "loader-rt run --help": [PY, "-m", "loader_rt", "run", "--help"],
    "loader-rt run --sim": [PY, "-m", "loader_rt", "run", "--sim"],
    "loader-rt run --sim --profile three-axis-1khz --duration 1": [
        PY, "-m", "loader_rt", "run", "--sim", "--profile", "three-axis-1khz", "--duration", "1"],
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--no-bytecode", action="store_true",
                        help="keep PYTHONDONTWRITEBYTECODE if set (compile from source each time)")
    args = parser.parse_args()
    env = dict(os.environ)
    if not args.no_bytecode:
        # as an installed package starts: from cached bytecode (a workspace that sets
        # PYTHONDONTWRITEBYTECODE compiles every module from source in every process)
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for argv in COMMANDS.values():  # warm-up: the bytecode cache, the page cache
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
    for _ in range(args.runs):
        for name, argv in COMMANDS.items():
            t0 = time.perf_counter()
            subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
            times[name].append(time.perf_counter() - t0)
    floor = statistics.median(times["import numpy, can, cantools, asyncio (floor)"])
    print(f"{'command':<62}{'min':>8}{'median':>8}{'max':>8}{'- floor':>9}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:<62}{min(ts):>8.3f}{med:>8.3f}{max(ts):>8.3f}{med - floor:>+9.3f}")
    cached = "from source" if env.get("PYTHONDONTWRITEBYTECODE") else "cached bytecode"
    print(f"(seconds of wall time, {args.runs} interleaved runs each after a warm-up; {cached})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
