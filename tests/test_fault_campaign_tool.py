"""``tools/fault_campaign.py``: the issue-8 fault campaign across processes.

The smoke test runs the tool as a subprocess for one fault (python-can-remote
server, ``loader-rt plant`` and ``loader-rt run`` as their own processes, the
third node and the recorder in the tool) and checks its row passes. The other
tests check the tool's cross-process judge on hand-made recordings: a force the
daemon did not command is caught, and a frame the third node injected is never
taken for one of the daemon's commands.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest
from conftest import load_tool

from loader_rt.codec import Codec
from loader_rt.config import load_profile
from loader_rt.messages import Axis, CommandMode, ForceCommand, LoaderState

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "fault_campaign.py"


def _tool() -> ModuleType:
    return load_tool("fault_campaign")


@pytest.mark.timeout(90)
def test_foreign_force_command_row_passes_across_processes() -> None:
    result = subprocess.run(
        [sys.executable, str(TOOL), "--only", "foreign ForceCmd 400 N", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=75, check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    (row,) = report["rows"]
    assert row["fault"] == "foreign ForceCmd 400 N"
    assert row["passed"] is True, row["observed"]
    # the judge saw the daemon react and the loader stay on the daemon's commands
    assert "foreign_sender" in row["observed"]
    assert " 0 of " in row["observed"] and "engaged samples off the daemon's law" in row["observed"]
    assert report["conditions"]["bus"].startswith("python-can-remote on 127.0.0.1")


def test_unknown_fault_name_is_a_one_line_error() -> None:
    result = subprocess.run([sys.executable, str(TOOL), "--only", "no such fault"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "unknown fault" in result.stderr


def _recording(frames: list[tuple[float, int, bytes]], injected: list[tuple[float, int, bytes]]
               ) -> SimpleNamespace:
    """A stand-in for one run: the recorder's frames and the third node's sent frames."""
    fc = _tool()
    profile = load_profile("dms-pitch")
    recorded = [fc.Frame(t, arb_id, data) for t, arb_id, data in sorted(frames + injected)]
    recorder = SimpleNamespace(frames_since=lambda i: recorded[i:])
    inj = SimpleNamespace(sent=[(a, d) for _, a, d in injected],
                          sent_at=[t - 1e-4 for t, _, _ in injected])
    ctx = SimpleNamespace(profile=profile, period_s=profile.period_s, recorder=recorder, inj=inj,
                          t_engaged=-math.inf, t_exit=math.inf)
    return SimpleNamespace(fc=fc, ctx=ctx)


def _state(codec: Codec, force_n: float) -> tuple[int, bytes]:
    return codec.encode(LoaderState(Axis.PITCH, 0.001, 0.0, force_n, True, CommandMode.LEGACY,
                                    False, False))


def test_a_force_the_daemon_did_not_command_is_caught() -> None:
    """0.6 s of the loader rendering the daemon's 10 N, then one sample at 400 N: that
    sample is off the daemon's law and the step is seen; the injected 400 N ForceCmd
    (sent by the third node) does not count as the daemon's."""
    daemon, loader, third = Codec(), Codec(), Codec()
    frames = [(0.0, *daemon.encode(ForceCommand(Axis.PITCH, 10.0)))]
    frames += [(0.001 * (i + 1), *_state(loader, 10.0)) for i in range(600)]
    injected = [(0.6005, *third.encode(ForceCommand(Axis.PITCH, 400.0)))]
    frames.append((0.601, *_state(loader, 400.0)))
    run = _recording(frames, injected)
    seen = run.fc.observe(run.ctx)
    assert seen.injected_seen == 1 and seen.counter_jumps == 0
    assert [f for _, f in seen.forces] == [10.0]  # the daemon's commands only
    assert seen.foreign_samples() == 1
    assert seen.max_step_n() == pytest.approx(390.0)
    judged = [s for s in seen.states if s.explained is not None]
    # samples within the loader's fade-in after engaging are not judged
    guard = run.ctx.profile.loader.fade_in_s + 2 * run.ctx.period_s
    assert min(s.t_s for s in judged) >= 0.001 + guard - 1e-9
    assert all(s.explained for s in judged[:-1])


def test_a_clean_recording_has_no_foreign_sample() -> None:
    daemon, loader = Codec(), Codec()
    frames: list[tuple[float, int, bytes]] = []
    for k in range(20):  # a ForceCmd per frame, the loader rendering it until the next
        t0 = k * 0.03125
        force = 10.0 + 0.5 * k
        frames.append((t0, *daemon.encode(ForceCommand(Axis.PITCH, force))))
        frames += [(t0 + 0.001 * (i + 1), *_state(loader, force)) for i in range(30)]
    run = _recording(frames, [])
    seen = run.fc.observe(run.ctx)
    assert seen.foreign_samples() == 0
    assert sum(s.explained is True for s in seen.states) > 300
    assert seen.max_residual_n() <= 0.05
