"""``loader-rt run`` against ``loader-rt plant`` in another process, over python-can-remote.

Three processes on one loopback python-can-remote server: the virtual loader, the
feel-computer daemon (real time, no ``--sim``) and a recording client in the test.
SIGTERM to the daemon must fade the force commands out over ``fade_out_s``, then
disengage the axis, then exit 0 with its JSON summary.
"""

from __future__ import annotations

import itertools
import json
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest
from conftest import stop_process, wait_for

from loader_rt.bus import Frame
from loader_rt.codec import Codec, FrameError
from loader_rt.config import BusConfig, load_profile
from loader_rt.messages import (
    Axis,
    ControlCommand,
    ControlRequest,
    ForceCommand,
    LoaderState,
    Message,
)
from loader_rt.testing.recorder import BusRecorder

PROFILE = load_profile("dms-pitch")
PILOT_N = 20.0


@dataclass(frozen=True, slots=True)
class Record:
    arrival_s: float
    """``time.monotonic()`` when the test client received the frame."""
    timestamp_s: float
    """The frame's python-can timestamp (the server's relay time, wall clock)."""
    msg: Message


class Recorder(BusRecorder[Message]):
    """Records and decodes every frame the client bus sees, on a thread (the shared
    threaded recorder).

    One codec decodes the whole stream in order, so its E2E counters show whether
    the recorder missed a frame (``codec.counter_jumps``).
    """

    def __init__(self, channel: str) -> None:
        self.codec = Codec()  # before the thread starts
        super().__init__(BusConfig(interface="remote", channel=channel), self._decode)

    def _decode(self, frame: Frame) -> Message | None:
        try:
            return self.codec.decode(frame.arbitration_id, bytes(frame.data))
        except FrameError:
            return None  # counted in codec.rejected, asserted by the test

    def snapshot(self) -> list[Record]:
        """The frames decoded so far, in arrival order."""
        return [Record(r.arrival_s, r.frame.timestamp, r.decoded) for r in self.since()
                if r.decoded is not None]


def _pitch_forces(records: list[Record]) -> list[tuple[float, float]]:
    """``(timestamp_s, force_n)`` of the ForceCmd_Pitch frames among ``records``."""
    return [(r.timestamp_s, r.msg.force_n) for r in records
            if isinstance(r.msg, ForceCommand) and r.msg.axis is Axis.PITCH]



@pytest.mark.timeout(90)
def test_daemon_fades_out_and_disengages_on_sigterm_over_remote_bus(remote_server: str) -> None:
    bus_args = ["-i", "remote", "-c", remote_server, "--profile", "dms-pitch"]
    plant = subprocess.Popen(
        [sys.executable, "-m", "loader_rt", "plant", *bus_args, "--input", "step:20"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    daemon: subprocess.Popen[str] | None = None
    recorder: Recorder | None = None
    try:
        recorder = Recorder(remote_server)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "loader_rt", "run", *bus_args, "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        rec = recorder
        procs = {"plant": plant, "daemon": daemon}

        def engaged() -> bool:
            # the pilot's 20 N step is on from the plant's t = 0: once the daemon engages,
            # the force commands hold the stick against it (K x = 20 N at equilibrium)
            forces = [f for _, f in _pitch_forces(rec.snapshot()[-1000:])]
            return len(forces) >= 10 and all(abs(f) > 0.5 * PILOT_N for f in forces[-5:])

        def holding() -> bool:
            # settled: the last half second of force commands (16 frames) hold the
            # pilot's 20 N; how long the take-over from the end stop takes in real time
            # depends on the machine's load, so it is waited for, not assumed
            forces = [f for _, f in _pitch_forces(rec.snapshot()[-2000:])][-16:]
            return len(forces) == 16 and all(
                abs(abs(f) - PILOT_N) <= 0.2 * PILOT_N for f in forces)

        wait_for("engaged force commands", engaged, procs, 30.0)
        n_engaged = len(recorder.snapshot())
        run_until = time.monotonic() + 1.5
        wait_for("1.5 s of running", lambda: time.monotonic() >= run_until,
                 procs, 10.0)
        wait_for("the pilot's 20 N held", holding, procs, 30.0)
        n_before = len(recorder.snapshot())
        daemon.send_signal(signal.SIGTERM)
        t_term = time.monotonic()
        out, err = daemon.communicate(timeout=15)
        exit_s = time.monotonic() - t_term
        assert daemon.returncode == 0, err
        assert exit_s < PROFILE.fade_out_s + 5.0
        assert "SIGTERM: fading out" in err

        summary = json.loads(out)
        assert summary["frames"] > 0
        assert summary["axes"]["pitch"]["phase"] == "stopped"
        events = [e["event"] for e in summary["events"]]
        assert "stop requested: fading out" in events
        assert "pitch: faded out, disengaged" in events

        # the loader keeps streaming: wait until it has reported for a while after the
        # daemon's exit (longer than its command watchdog)
        n_exit = len(recorder.snapshot())
        states_after = round(3 * PROFILE.loader.watchdog_timeout_s
                             / PROFILE.loader.sample_period_s)
        wait_for("loader state after the daemon exited",
                 lambda: len(rec.snapshot()) - n_exit >= states_after, {"plant": plant}, 15.0)
        frames = recorder.snapshot()
        assert sum(recorder.codec.rejected.values()) == 0 and recorder.codec.counter_jumps == 0

        pre = [f for _, f in _pitch_forces(frames[n_engaged:n_before])][-16:]
        assert len(pre) == 16
        level = statistics.median(abs(f) for f in pre)
        assert level == pytest.approx(PILOT_N, rel=0.2)  # holding the pilot's 20 N step

        after = frames[n_before:]
        disengage = [i for i, r in enumerate(after)
                     if isinstance(r.msg, ControlCommand) and r.msg.axis is Axis.PITCH
                     and r.msg.request is ControlRequest.DISENGAGE]
        end = disengage[0] if disengage else len(after)
        fade = [(t, abs(f)) for t, f in _pitch_forces(after[:end])]
        # the fade starts at the last command still at the held level
        start = max((i for i, (_, f) in enumerate(fade) if f >= 0.97 * level), default=0)
        fade = fade[start:]
        assert fade, "no force commands after SIGTERM"
        forces = [f for _, f in fade]
        summary_text = ", ".join(f"{f:.2f}" for f in forces)
        # no step to zero: intermediate values over ~fade_out_s / T frames (16 in dms-pitch)
        n_nominal = PROFILE.fade_out_s / PROFILE.period_s
        middle = [f for f in forces if 0.1 * level < f < 0.9 * level]
        assert len(middle) >= 0.5 * n_nominal - 2, summary_text
        assert len(forces) <= 1.5 * n_nominal + 2, summary_text
        assert all(b <= a + 0.05 * level for a, b in itertools.pairwise(forces)), summary_text
        span_s = fade[-1][0] - fade[0][0]
        assert 0.4 * PROFILE.fade_out_s < span_s < PROFILE.fade_out_s + 3.0, summary_text
        # then the axis is released: Control_Pitch DISENGAGE, after forces down to ~0
        assert disengage, f"no Control_Pitch DISENGAGE after the fade (forces: {summary_text})"
        assert forces[-1] < 0.1 * level, f"last force before disengage: {summary_text}"

        # released cleanly: passive and not latched by the command watchdog
        states = [r.msg for r in after[end:] if isinstance(r.msg, LoaderState)]
        assert states, "no loader state after the fade"
        last_state = states[-1]
        assert not last_state.engaged
        assert not last_state.watchdog_latched and not last_state.fault

        plant.send_signal(signal.SIGTERM)
        assert plant.wait(10) == 0
        assert plant.stderr is not None
        assert plant.stderr.read().startswith("loader-rt plant: dms-pitch")
    finally:
        if recorder is not None:
            recorder.close()
        if daemon is not None:
            stop_process(daemon)
        stop_process(plant)
        if plant.stderr:
            plant.stderr.close()
