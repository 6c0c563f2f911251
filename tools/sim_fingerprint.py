"""Did a change move a number? A fingerprint of whole simulated runs, compared bit for bit.

    .venv/bin/python tools/sim_fingerprint.py dump before.pkl      # on the code before
    .venv/bin/python tools/sim_fingerprint.py compare before.pkl   # on the change

Runs nine simulated ``run --sim`` scenarios (every built-in profile, legacy and
gradient mode, step, sine and chirp pilots, a mode switch) in one process, in a
fixed order, and keeps what they computed: the loader-rate traces of every axis, the
feel computer's frame traces, sample and frame counts, and the run summary.
``compare`` runs them again and lists every difference (an array: how many values
differ and by how much); "IDENTICAL" when nothing moved. For a speed change that
must not change any result. Wall-clock figures in the summary are ignored.
``--rtol R`` accepts numbers within a relative R (``|a - b| <= R * max(|a|, |b|)``,
for a change allowed to move results at rounding level) and always prints the
largest relative deviation found.

The order does not matter: the plant keeps no module state (each loader owns its
held-law maps, and a map is a function of its key, used from a law's first sample
on), so a case gives the same bits in a fresh process and after any other case
(``tests/test_sim_determinism.py``). A dump made before that change integrated a
law's first sample step by step: compare with it at ``--rtol 1e-9``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np

from loader_rt.config import load_profile
from loader_rt.messages import CommandMode
from loader_rt.runtime.daemon import Daemon, RunOptions

CASES: tuple[tuple[str, dict[str, Any], float], ...] = (
    ("dms-pitch", {}, 6.0),
    ("f5e-pitch", {}, 4.0),
    ("three-axis-1khz", {}, 2.0),
    ("dms-pitch", {"pilot": "sine:10@2"}, 3.0),
    ("dms-pitch", {"switch_mode_at_s": 2.0}, 4.0),
    ("f5e-pitch", {"pilot": "chirp:10@0.5-4:3"}, 3.0),
    ("t38-pitch", {}, 3.0),
    ("three-axis-1khz", {"mode": "legacy"}, 1.5),
    ("dms-pitch", {"mode": "gradient"}, 3.0),
    ("dms-pitch", {"mode": "compensated"}, 3.0),
)
_WALL = ("wall", "elapsed", "cpu")


def _one(name: str, extra: dict[str, Any], seconds: float) -> dict[str, Any]:
    profile = load_profile(name)
    options: dict[str, Any] = {"sim": True, "simulated_clock": True, "duration_s": seconds,
                               "pilot": "step:20", **extra}
    mode = options.pop("mode", None)
    if mode == "compensated":
        profile = profile.replace(mode=CommandMode.LEGACY, compensated=True)
    elif mode is not None:
        profile = profile.replace(mode=CommandMode[mode.upper()])
    daemon = Daemon(profile, RunOptions(**options), say=lambda text: None)
    summary = asyncio.run(daemon.run())
    assert daemon.world is not None and daemon.loop is not None
    out: dict[str, Any] = {"summary": json.loads(json.dumps(summary, default=str)),
                           "samples": daemon.world.loader.samples,
                           "tx": daemon.world.loader.tx_frames}
    for axis, tr in daemon.world.traces.items():
        out[f"loader.{axis.label}"] = np.vstack(
            [np.asarray(tr.time_s), np.asarray(tr.position_m), np.asarray(tr.force_n)])
    for axis, rt in daemon.loop.axes.items():
        out[f"frame.{axis.label}"] = np.vstack(
            [np.asarray(rt.trace.time_s), np.asarray(rt.trace.position_m),
             np.asarray(rt.trace.command_n)])
    return out


def fingerprint() -> dict[str, Any]:
    """Every case's results, keyed by the case."""
    return {f"{name}{sorted(extra.items())}": _one(name, extra, s) for name, extra, s in CASES}


WORST = [0.0, ""]
"""The largest relative deviation a comparison met, and where."""


def _relative(a: Any, b: Any) -> Any:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(scale > 0, np.abs(a - b) / scale, 0.0)
    return np.where(np.isnan(a) & np.isnan(b), 0.0, rel)


def _note(rel: float, path: str) -> None:
    if rel > WORST[0]:
        WORST[0], WORST[1] = rel, path


def differences(a: Any, b: Any, path: str = "", rtol: float = 0.0) -> list[str]:
    """What differs between two fingerprints beyond ``rtol`` (empty: within it; with
    ``rtol = 0``: bit for bit the same)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return _dict_differences(a, b, path, rtol)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return _array_differences(a, b, path, rtol)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in differences(x, y, f"{path}[{i}]", rtol)]
    if a != b and not any(w in path for w in _WALL):
        numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (a, b))
        if numbers:
            rel = float(_relative(a, b))
            _note(rel, path)
            if rel <= rtol:
                return []
        return [f"{path}: {a!r} vs {b!r}"]
    return []


def _dict_differences(a: dict[Any, Any], b: dict[Any, Any], path: str, rtol: float) -> list[str]:
    out: list[str] = []
    for key in sorted(set(a) | set(b), key=str):
        if key not in a or key not in b:
            out.append(f"{path}.{key}: only on one side")
        else:
            out += differences(a[key], b[key], f"{path}.{key}", rtol)
    return out


def _array_differences(a: np.ndarray, b: np.ndarray, path: str, rtol: float) -> list[str]:
    if a.shape != b.shape:
        return [f"{path}: shape {a.shape} vs {b.shape}"]
    if np.array_equal(a, b, equal_nan=True):
        return []
    rel = _relative(a, b)
    _note(float(np.nanmax(rel)), path)
    bad = rel > rtol
    if not bad.any():
        return []
    worst = float(np.nanmax(np.abs(a - b)))
    return [f"{path}: {int(np.sum(bad))} of {a.size} differ beyond {rtol:g}, max |diff| "
            f"{worst:g}, max relative {float(np.nanmax(rel)):.3g}"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("dump", "compare"))
    parser.add_argument("file", type=Path)
    parser.add_argument("--rtol", type=float, default=0.0,
                        help="accept numbers within this relative deviation (default 0: bits)")
    args = parser.parse_args()
    now = fingerprint()
    if args.action == "dump":
        with args.file.open("wb") as f:
            pickle.dump(now, f)
        print(f"{len(now)} runs written to {args.file}")
        return 0
    with args.file.open("rb") as f:
        before = pickle.load(f)  # a file this script wrote: trusted
    found = differences(before, now, rtol=args.rtol)
    if found:
        print("\n".join(found[:60]))
    else:
        print("IDENTICAL" if WORST[0] == 0.0 else f"WITHIN rtol {args.rtol:g}")
    print(f"largest relative deviation: {WORST[0]:.3g}" + (f" at {WORST[1]}" if WORST[1] else ""))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
