"""The monitor on a live bus: in-process virtual, and python-can-remote over loopback.

Real time, about a second per test; assertions have tolerances that cannot
flake (frames are paced on absolute deadlines, so the mean rate holds even
when the sender thread is descheduled for a while).
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator

import pytest
from monitor_report import one_channel

from loader_rt.bus import make_frame, open_bus
from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.config import BusConfig
from loader_rt.messages import Axis, CommandMode, FeelTiming, GradientCommand, LoaderState
from loader_rt.monitor.analyzer import Analyzer
from loader_rt.monitor.sources import LiveSource

RATE_HZ = 1000.0


class Sender(threading.Thread):
    """Sends LoaderState_Pitch + GradientCmd_Pitch at 1 kHz and FeelTiming at 100 Hz."""

    def __init__(self, config: BusConfig, *, duration_s: float | None) -> None:
        super().__init__(daemon=True)
        self.config = config
        self.duration_s = duration_s
        self.stop = threading.Event()
        self.sent: dict[int, int] = {}
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            codec = Codec()
            bus = open_bus(self.config)
            try:
                start = time.monotonic()
                k = 0
                while not self.stop.is_set():
                    deadline = start + k / RATE_HZ
                    if self.duration_s is not None and deadline - start >= self.duration_s:
                        break
                    delay = deadline - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)  # pacing the sender, not waiting for a result
                    msgs: list = [LoaderState(Axis.PITCH, 0.01, 0.0, 1.0, True,
                                              CommandMode.GRADIENT, False, False),
                                  GradientCommand(Axis.PITCH, 1750.0, 20.0, 0.0)]
                    if k % 10 == 0:
                        msgs.append(FeelTiming(k % 65536, 25, 100, 0, 0))
                    for m in msgs:
                        arb_id, data = codec.encode(m)
                        bus.send(make_frame(arb_id, data))
                        self.sent[arb_id] = self.sent.get(arb_id, 0) + 1
                    k += 1
            finally:
                bus.shutdown()
        except BaseException as err:  # surfaced by the test
            self.error = err


def test_in_process_virtual_bus() -> None:
    config = BusConfig(interface="virtual", channel=f"monitor-{uuid.uuid4().hex}")
    codec = Codec()
    analyzer = Analyzer(codec)
    with LiveSource(config) as source:  # open before the sender so nothing is missed
        sender = Sender(config, duration_s=0.8)
        sender.start()
        for frame in source.frames(duration_s=5.0):
            if frame is not None:
                analyzer.feed_frame(frame)
            elif not sender.is_alive():
                break  # sender done and the queue drained
        sender.join(timeout=5)
    assert sender.error is None
    assert not sender.is_alive()
    report = analyzer.report()
    state = one_channel(report)["messages"]["LoaderState_Pitch"]
    # the virtual bus is lossless: every frame sent was seen, with python-can timestamps
    for arb_id, n in sender.sent.items():
        assert one_channel(report)["messages"][codec.message_name(arb_id)]["count"] == n
    assert 0.8 * 800 <= state["count"] <= 1.2 * 800
    assert state["rate_hz"] == pytest.approx(RATE_HZ, rel=0.2)
    assert one_channel(report)["feel_timing"]["frames"] == sender.sent[codec.frame_id(FeelTiming)]
    assert one_channel(report)["loop_latency_ms"]["count"] > 0.8 * state["count"]
    assert 0 < one_channel(report)["bus_load_percent"] < 100
    assert state["e2e_errors"] == 0


def test_cli_on_virtual_bus_json(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"monitor-{uuid.uuid4().hex}"
    sender = Sender(BusConfig(interface="virtual", channel=channel), duration_s=None)
    sender.start()
    try:
        code = main(["monitor", "-i", "virtual", "-c", channel, "--duration", "0.6", "--json"])
    finally:
        sender.stop.set()
        sender.join(timeout=5)
    assert sender.error is None
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    state = one_channel(report)["messages"]["LoaderState_Pitch"]
    assert 0.5 * 600 <= state["count"] <= 1.2 * 600
    assert state["rate_hz"] == pytest.approx(RATE_HZ, rel=0.2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def remote_server() -> Iterator[str]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "--interface", "virtual",
         "--channel", f"remote-{uuid.uuid4().hex}", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 15.0
        while True:  # bounded wait for the server's socket
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
                break
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("python-can-remote server did not start")
            time.sleep(0.05)
        yield f"ws://127.0.0.1:{port}/"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_over_python_can_remote(remote_server: str) -> None:
    config = BusConfig(interface="remote", channel=remote_server)
    codec = Codec()
    analyzer = Analyzer(codec)
    with LiveSource(config) as source:
        sender = Sender(config, duration_s=0.8)
        sender.start()
        quiet = 0
        for frame in source.frames(duration_s=8.0, poll_s=0.1):
            if frame is not None:
                analyzer.feed_frame(frame)
                quiet = 0
            elif not sender.is_alive():
                quiet += 1
                if quiet >= 5:  # 0.5 s without frames after the sender finished
                    break
        sender.join(timeout=5)
    assert sender.error is None
    report = analyzer.report()
    state = one_channel(report)["messages"]["LoaderState_Pitch"]
    sent = sender.sent[codec.frame_id(LoaderState, Axis.PITCH)]
    assert 0.8 * sent <= state["count"] <= sent
    assert state["rate_hz"] == pytest.approx(RATE_HZ, rel=0.2)
    assert one_channel(report)["messages"]["GradientCmd_Pitch"]["count"] > 0
