"""Issue 19 point 8: a simulated run gives the same bits whatever ran before it.

The plant keeps no module state (its held-law maps belong to the loader and are a
function of their key), so the same ``run --sim`` on the simulated clock gives the
same loader and frame traces, bit for bit, in a fresh process and after other runs
in this one (``tools/sim_fingerprint.py`` compares whole sets of runs the same way).
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from loader_rt.config import load_profile
from loader_rt.messages import CommandMode
from loader_rt.runtime.daemon import Daemon, RunOptions

ROOT = Path(__file__).resolve().parents[1]


def run_bits(profile_name: str, pilot: str, seconds: float, mode: str = "") -> str:
    """SHA-256 of everything a simulated run computed: every loader-rate and frame
    trace (their raw float bytes) and the sample and frame counts."""
    profile = load_profile(profile_name)
    if mode:
        profile = profile.replace(mode=CommandMode[mode.upper()])
    options = RunOptions(sim=True, simulated_clock=True, duration_s=seconds, pilot=pilot)
    daemon = Daemon(profile, options, say=lambda text: None)
    asyncio.run(daemon.run())
    assert daemon.world is not None and daemon.loop is not None
    digest = hashlib.sha256()
    loader = daemon.world.loader
    digest.update(f"{loader.samples} {loader.tx_frames} {loader.rx_frames}".encode())
    for _axis, tr in sorted(daemon.world.traces.items(), key=lambda item: item[0].label):
        for arr in (tr.time_s, tr.position_m, tr.force_n):
            digest.update(np.asarray(arr).tobytes())
    for _axis, rt in sorted(daemon.loop.axes.items(), key=lambda item: item[0].label):
        for seq in (rt.trace.time_s, rt.trace.position_m, rt.trace.command_n):
            digest.update(np.asarray(seq, dtype=float).tobytes())
    return digest.hexdigest()


RUN = ("dms-pitch", "step:20", 2.0, "gradient")
OTHER = ("dms-pitch", "sine:10@2", 1.5, "")
"""The same axis with other laws: a cache shared between runs would be warm for RUN."""


def test_a_run_gives_the_same_bits_after_another_run_and_in_a_fresh_process() -> None:
    first = run_bits(*RUN)
    other = run_bits(*OTHER)
    again = run_bits(*RUN)
    assert other != first  # (a digest that ignores the run would pass vacuously)
    assert again == first, "the run's bits depend on what ran before it in the process"
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from test_sim_determinism import "
            "RUN, run_bits; print(run_bits(*RUN))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "tests")], env=env,
                         capture_output=True, text=True, check=True, timeout=120).stdout
    assert out.strip().splitlines()[-1] == first, "a fresh process gives other bits"
