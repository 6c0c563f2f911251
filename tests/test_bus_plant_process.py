"""``loader-rt plant`` as its own process: clean stops on signals, a lost transport is
one error line and exit code 3 (python-can-remote on 127.0.0.1, server stopped)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import uuid

import pytest
from conftest import RemoteServer, stop_process

from loader_rt.cli.plant import EXIT_BUS_LOST


class Plant:
    """``loader-rt plant`` in a subprocess, its stderr collected on a thread."""

    def __init__(self, *bus_args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "loader_rt", "plant", "--profile", "dms-pitch", *bus_args],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        self.lines: list[str] = []
        self.started = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            if line.startswith("loader-rt plant: dms-pitch"):
                self.started.set()
        self.started.set()  # exited: stop waiting

    def wait_started(self) -> None:
        assert self.started.wait(60), "plant did not start"
        assert self.proc.poll() is None, self.lines

    def finish(self) -> int:
        code = self.proc.wait(60)
        self._reader.join(10)
        assert self.proc.stderr is not None
        self.proc.stderr.close()
        return code


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["SIGTERM", "SIGINT", "SIGHUP"])
def test_each_stop_signal_mid_run_is_a_clean_exit(sig: signal.Signals) -> None:
    plant = Plant("-i", "virtual", "-c", f"plant-signal-{uuid.uuid4().hex}")
    try:
        plant.wait_started()
        plant.proc.send_signal(sig)
        code = plant.finish()
    finally:
        stop_process(plant.proc)
    assert code == 0, plant.lines
    assert any(x.startswith("loader-rt plant: stopped after") for x in plant.lines)
    assert not any("Traceback" in x or "error" in x for x in plant.lines), plant.lines


def test_a_stopped_remote_server_ends_the_plant_with_exit_3(
        can_remote_server: RemoteServer) -> None:
    plant = Plant("-i", "remote", "-c", can_remote_server.url)
    try:
        plant.wait_started()
        can_remote_server.stop()
        code = plant.finish()
    finally:
        stop_process(plant.proc)
    assert code == EXIT_BUS_LOST == 3, plant.lines
    errors = [x for x in plant.lines if "error:" in x]
    assert len(errors) == 1 and "is gone" in errors[0], plant.lines
    assert not any("Traceback" in x or x.startswith(" ") for x in plant.lines), plant.lines
    # the stop summary is still printed
    assert any(x.startswith("loader-rt plant: stopped after") for x in plant.lines)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["SIGTERM", "SIGINT", "SIGHUP"])
def test_a_signal_during_a_blocked_start_up_is_a_clean_exit(sig: signal.Signals) -> None:
    """Start-up window: the bus open hangs (a server that accepts and never answers the
    websocket handshake); the signal must still end the process, cleanly."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        server.settimeout(60)
        port = server.getsockname()[1]
        plant = Plant("-i", "remote", "-c", f"ws://127.0.0.1:{port}/")
        try:
            conn, _ = server.accept()
            with conn:
                conn.settimeout(60)
                assert b"Upgrade" in conn.recv(4096)  # the plant now waits for the answer
                plant.proc.send_signal(sig)
                code = plant.finish()
        finally:
            stop_process(plant.proc)
    assert code == 0, plant.lines
    assert not any("Traceback" in x or "error" in x for x in plant.lines), plant.lines
