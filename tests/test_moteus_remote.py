"""``loader-rt run`` against ``loader-rt plant --protocol moteus`` in another process,
over python-can-remote on 127.0.0.1 with CAN FD frames (the relay carries ``is_fd``,
``bitrate_switch`` and 64-byte data): the daemon engages the emulated controller;
SIGKILLed, the controller's per-command watchdog latches mode 11 (replies read with the
upstream ``moteus.protocol.parse_registers``)."""

from __future__ import annotations

import signal
import subprocess
import time
from typing import NamedTuple

import moteus
import pytest
from conftest import decoded, loader_rt, stop_process, wait_for

from loader_rt.bus import Frame, make_frame, open_bus
from loader_rt.config import BusConfig
from loader_rt.moteus import protocol as p
from loader_rt.testing.recorder import BusRecorder

R = moteus.Register


class Said(NamedTuple):
    """One moteus frame as the upstream library parses it."""

    reply: bool
    fd: bool
    brs: bool
    values: dict[int, float]


def _said(frame: Frame) -> Said | None:
    if not frame.is_extended_id:
        return None
    parsed = moteus.protocol.parse_registers(bytes(frame.data))
    reply = not frame.arbitration_id & p.REPLY_REQUESTED
    return Said(reply, frame.is_fd, frame.bitrate_switch,
                parsed.response if reply else parsed.command)


def _replies(rec: BusRecorder[Said], since: int = 0) -> list[dict[int, float]]:
    return [said.values for said in decoded(rec, since) if said.reply]



@pytest.mark.timeout(120)
def test_sigkill_the_daemon_latches_the_watchdog_across_processes(remote_server: str) -> None:
    bus_args = ["-i", "remote", "-c", remote_server, "--profile", "dms-pitch-moteus"]
    plant = loader_rt("plant", "--protocol", "moteus", *bus_args)
    rec: BusRecorder[Said] = BusRecorder(BusConfig(interface="remote", channel=remote_server,
                                                   fd=True), _said)
    daemon: subprocess.Popen[str] | None = None
    try:
        daemon = loader_rt("run", *bus_args)
        wait_for("the controller in position mode",
                 lambda: any(v.get(R.MODE) == 10 for v in _replies(rec)),
                 {"plant": plant, "daemon": daemon}, 40.0)
        said = decoded(rec)
        assert said and all(s.fd and s.brs for s in said)  # FD frames end to end
        daemon.send_signal(signal.SIGKILL)  # no goodbye: no stop command
        daemon.wait(10)
        n_kill = len(rec)
        # nobody queries now: the recorder asks (a query writes nothing, feeds nothing)
        asker = open_bus(BusConfig(interface="remote", channel=remote_server, fd=True))
        try:
            query = make_frame(p.arbitration_id(0, 1), p.query_frame(), fd=True, extended=True)

            def latched() -> bool:
                asker.send(query)
                time.sleep(0.02)  # one query per 20 ms against the deadline
                return any(v.get(R.MODE) == 11 for v in _replies(rec, n_kill))

            wait_for("mode 11", latched, {"plant": plant}, 20.0)
        finally:
            asker.shutdown()
    finally:
        if daemon is not None:
            stop_process(daemon)
        stop_process(plant)
        rec.close()
