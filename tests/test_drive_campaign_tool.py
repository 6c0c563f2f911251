"""``tools/drive_campaign.py``: the drive fault campaigns across processes (issues 20,
23, 24).

The smoke test runs the tool as a subprocess for its refusal rows (two ODrive, one
moteus, one CiA 402: a profile the drive cannot render is one line, exit 2, no frame on
the bus: a few seconds); the real-time rows (daemon killed, streams lost, a drive error
and the operator's re-arm, a second sender) take a few minutes together and are run
by hand, their figures in the README (each is also a simulated-clock test:
tests/test_odrive_closed_loop.py, tests/test_drive_faults.py). The bus-side judge is
checked on hand-made frame sequences.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import load_tool

from loader_rt.odrive import protocol as p

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "drive_campaign.py"


def _tool() -> ModuleType:
    return load_tool("drive_campaign")


@pytest.mark.timeout(120)
def test_refusal_rows_pass_across_processes() -> None:
    rows = ["b below b_min", "force beyond the torque range", "K above the kp ceiling",
            "gradient mode"]  # (ODrive, ODrive, moteus, CiA 402)
    argv = [sys.executable, str(TOOL), "--drive", "all", "--json"]
    for row in rows:
        argv += ["--only", row]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=110, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    results = json.loads(done.stdout)
    assert [r["row"] for r in results] == rows and all(r["passed"] for r in results)
    assert all("0 frames on the bus" in r["detail"] for r in results)


def test_frames_to_the_safe_law_count_setpoints_up_to_the_first_gains_frame() -> None:
    tool = _tool()
    sp = tool.Seen(0, p.Cmd.SET_INPUT_POS, p.SetInputPos(0.0, 0.0, 0.0))
    hb = tool.Seen(0, p.Cmd.HEARTBEAT, p.Heartbeat(0, 8))
    gain = tool.Seen(0, p.Cmd.SET_VEL_GAINS, p.SetVelGains(1.0, 0.0))
    other = tool.Seen(1, p.Cmd.SET_POS_GAIN, p.SetPosGain(1.0))  # another node's: not ours
    seen = [hb, sp, sp, other, sp, gain, sp]
    assert tool._frames_to_safe_law(seen, 0) == 3
    assert tool._frames_to_safe_law([hb, sp, sp], 0) is None
    # the last heartbeat before a gap of 20 setpoint frames
    stream = [hb, sp, hb, *[sp] * 20, hb]
    assert tool._last_before_gap(stream, p.Cmd.HEARTBEAT) == 2
    assert tool._last_before_gap([hb, *[sp] * 19], p.Cmd.HEARTBEAT) is None


def test_unknown_row_is_a_one_line_refusal() -> None:
    done = subprocess.run([sys.executable, str(TOOL), "--only", "nope"], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert "unknown row" in done.stderr
