"""Reading the monitor's JSON report in tests: one channel's block, the all-channel totals,
the defects it flags; and the daemon's own simulated log to judge."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from loader_rt.cli import main


def one_channel(report: dict[str, Any]) -> dict[str, Any]:
    """The block of the only channel of ``report`` (a test of one bus)."""
    channels = report["channels"]
    assert len(channels) == 1, f"expected one channel, got {sorted(channels)}"
    return next(iter(channels.values()))


def flags(report: dict[str, Any]) -> dict[str, int]:
    """The defects of the only channel of ``report``, as ``{"<message>.<defect>": count}``
    (late, stopped, e2e_errors, missed_estimated; absent as 1): {} for a clean log."""
    ch = one_channel(report)
    out = {}
    for name, m in ch["messages"].items():
        for key in ("late", "stopped", "e2e_errors", "missed_estimated"):
            if m[key]:
                out[f"{name}.{key}"] = m[key]
    for name in ch["absent"]:
        out[f"{name}.absent"] = 1
    return out


def monitor_json(capsys: pytest.CaptureFixture[str], path: Path,
                 *argv: str) -> tuple[int, dict[str, Any]]:
    """``loader-rt monitor <path> --json <argv>``: its exit code and its report."""
    capsys.readouterr()
    code = main(["monitor", str(path), "--json", *argv])
    return code, json.loads(capsys.readouterr().out)


def sim_log(tmp_path_factory: pytest.TempPathFactory, profile: str) -> Path:
    """The BLF log of ``loader-rt run --sim --profile <profile>`` for 1.5 s (the link
    against the emulated drive, simulated clock: the periods are exact)."""
    path = tmp_path_factory.mktemp(f"{profile}-log") / "run.blf"
    assert main(["run", "--sim", "--profile", profile, "--duration", "1.5",
                 "--log", str(path), "--json"]) == 0
    return path


def log_frames(path: Path) -> list[can.Message]:
    """Every frame of the log at ``path``, as python-can reads it."""
    return list(can.LogReader(str(path)))


def rewrite_log(src: Path, dst: Path,
                change: Callable[[list[can.Message]], list[can.Message]]) -> None:
    """``dst``: the frames of ``src`` as ``change`` makes them, in time order, as BLF."""
    frames = change(log_frames(src))
    with can.BLFWriter(str(dst)) as writer:
        for m in sorted(frames, key=lambda m: m.timestamp):
            writer.on_message_received(m)
