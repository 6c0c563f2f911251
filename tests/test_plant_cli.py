"""``loader-rt plant``: in-process on a virtual bus, and across processes over python-can-remote."""

from __future__ import annotations

import itertools
import re
import signal
import statistics
import subprocess
import sys
import time
import uuid

import pytest

from loader_rt.bus import open_bus
from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile, state_period_s
from loader_rt.messages import Axis, LoaderState

PERIOD_S = state_period_s(load_profile("dms-pitch"))  # one state per 4 samples


def test_plant_cli_on_virtual_bus_sends_one_state_frame_per_sample(
    capsys: pytest.CaptureFixture[str],
) -> None:
    channel = f"plant-cli-{uuid.uuid4().hex}"
    listener = open_bus(BusConfig(interface="virtual", channel=channel))
    try:
        rc = main(["plant", "-i", "virtual", "-c", channel, "--profile", "three-axis-1khz",
                   "--axes", "pitch,yaw", "--input", "yaw=step:30", "--duration", "0.1"])
        codec = Codec()
        frames: list[LoaderState] = []
        while (f := listener.recv(timeout=0)) is not None:
            msg = codec.decode(f.arbitration_id, bytes(f.data))
            assert isinstance(msg, LoaderState)
            frames.append(msg)
    finally:
        listener.shutdown()
    assert rc == 0
    err = capsys.readouterr().err
    assert err.startswith("loader-rt plant: three-axis-1khz, axes pitch,yaw")
    assert "stopped after 100 samples" in err
    # --duration 0.1 s: 100 samples at 1 kHz, a state per 4-ms slot of the samples' times
    # (loader.state_period_s = 4 ms); real time: a late last sample may open one more
    # slot, and each overrun (a sample past its deadline, the next ones later) one more
    overruns = int(re.search(r"(\d+) overruns", err).group(1))  # type: ignore[union-attr]
    pitch = [m for m in frames if m.axis is Axis.PITCH]
    assert len(frames) == 2 * len(pitch) and 25 <= len(pitch) <= 26 + overruns, overruns
    assert codec.counter_jumps == 0
    yaw = [m for m in frames if m.axis is Axis.YAW]
    assert yaw[-1].position_m > 0  # the pilot pushed the (passive) yaw pedals
    assert all(m.position_m == 0 for m in frames if m.axis is Axis.PITCH)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [(["--input", "bogus:3"], "unknown kind 'bogus'"),
     (["--input", "sine:10"], "expected sine:AMPLITUDE_N@FREQUENCY_HZ"),
     (["--axes", "pitch,roll"], "no axis 'roll'"),
     (["--input", "roll=step:3"], "axis 'roll' is not loaded")],
    ids=["unknown-input", "sine-without-frequency", "axis-not-in-profile", "input-axis"],
)
def test_plant_cli_errors_are_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["plant", "-i", "virtual", "-c", f"x-{uuid.uuid4().hex}", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.count("\n") == 1


def test_plant_process_over_remote_bus_streams_at_its_period(remote_server: str) -> None:
    plant = subprocess.Popen(
        [sys.executable, "-m", "loader_rt", "plant", "-i", "remote", "-c", remote_server,
         "--profile", "dms-pitch", "--input", "step:20"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    client = None
    try:
        client = open_bus(BusConfig(interface="remote", channel=remote_server))
        codec = Codec()
        arrivals: list[float] = []
        positions: list[float] = []
        deadline = time.monotonic() + 8.0
        while len(arrivals) < 300 and time.monotonic() < deadline:
            assert plant.poll() is None, "plant exited early"
            frame = client.recv(timeout=0.1)
            if frame is None:
                continue
            arrivals.append(time.monotonic())
            msg = codec.decode(frame.arbitration_id, bytes(frame.data))
            assert isinstance(msg, LoaderState) and msg.axis is Axis.PITCH
            positions.append(msg.position_m)
        assert len(arrivals) == 300, "state frames did not arrive"
        gaps = [b - a for a, b in itertools.pairwise(arrivals)]
        assert statistics.median(gaps) == pytest.approx(PERIOD_S, rel=0.25)
        assert codec.counter_jumps == 0 and sum(codec.rejected.values()) == 0
        assert positions[-1] > positions[0]  # the 20 N step moves the passive stick
        plant.send_signal(signal.SIGTERM)
        assert plant.wait(5) == 0
        err = plant.stderr.read() if plant.stderr else ""
        assert err.startswith("loader-rt plant: dms-pitch")
        assert "stopped after" in err
    finally:
        if client is not None:
            client.shutdown()
        if plant.poll() is None:
            plant.kill()
            plant.wait(5)
        if plant.stderr:
            plant.stderr.close()
