"""``loader-rt run`` against ``loader-rt plant --protocol cia402`` in another process,
over python-can-remote on 127.0.0.1: the daemon configures the emulated drive over SDO
and enables it on its SYNCs; SIGKILLed, the drive's heartbeat consumer quick-stops it
within its consumer time (EMCY 0x8130; read back by canopen's own SDO client); a new
daemon finds it quick-stopped and leaves it so (latched, exit 5)."""

from __future__ import annotations

import signal
import subprocess

import canopen
import pytest
from conftest import decoded, loader_rt, never_engaged, stop_process, wait_for

from loader_rt.bus import Frame
from loader_rt.canopen_net import object_dictionary
from loader_rt.cia402.objects import State, state_of
from loader_rt.config import BusConfig
from loader_rt.testing.recorder import BusRecorder

HOST_HEARTBEAT, DRIVE_HEARTBEAT, TPDO1, EMCY = 0x77F, 0x701, 0x181, 0x081
CONSUMER_S, DRIVE_HEARTBEAT_S = 0.1, 0.01  # the profile's consumer_time_ms, heartbeat_ms



def _id_data(frame: Frame) -> tuple[int, bytes] | None:
    if frame.is_error_frame or frame.is_extended_id:
        return None
    return frame.arbitration_id, bytes(frame.data)


def _states(frames: list[tuple[int, bytes]]) -> list[State | None]:
    return [state_of(int.from_bytes(d[:2], "little")) for i, d in frames if i == TPDO1]


@pytest.mark.timeout(120)
def test_sigkill_quick_stops_the_drive_and_a_new_daemon_leaves_it(remote_server: str) -> None:
    bus_args = ["-i", "remote", "-c", remote_server, "--profile", "dms-pitch-cia402"]
    plant = loader_rt("plant", "--protocol", "cia402", *bus_args)
    daemons: list[subprocess.Popen[str]] = []
    rec: BusRecorder[tuple[int, bytes]] = BusRecorder(
        BusConfig(interface="remote", channel=remote_server), _id_data)
    try:
        wait_for("the drive's boot-up message", lambda: (DRIVE_HEARTBEAT, b"\x00")
                 in decoded(rec), {"plant": plant}, 20.0)
        daemon = loader_rt("run", *bus_args)
        daemons.append(daemon)
        wait_for("the drive in OPERATION ENABLED",
                 lambda: State.OPERATION_ENABLED in _states(decoded(rec)),
                 {"plant": plant, "daemon": daemon}, 40.0)
        daemon.send_signal(signal.SIGKILL)  # no goodbye: no SHUTDOWN, no fade
        daemon.wait(10)
        wait_for("the drive's EMCY 0x8130",
                 lambda: (EMCY, bytes.fromhex("3081")[:2] + b"\x01" + bytes(5))
                 in decoded(rec), {"plant": plant}, 20.0)
        frames = decoded(rec)
        # on the drive's own clock: its heartbeats between the host's last and the EMCY
        last_host = max(k for k, (i, _) in enumerate(frames) if i == HOST_HEARTBEAT)
        emcy = next(k for k, (i, _) in enumerate(frames) if i == EMCY and k > last_host)
        beats = sum(1 for i, _ in frames[last_host:emcy] if i == DRIVE_HEARTBEAT)
        assert CONSUMER_S / DRIVE_HEARTBEAT_S - 2 <= beats <= CONSUMER_S / DRIVE_HEARTBEAT_S + 2
        # canopen's own SDO client reads the drive's word: QUICK STOP ACTIVE, no torque
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.05
        net.connect(interface="remote", channel=remote_server)
        try:
            node = net.add_node(1, object_dictionary(1))
            assert state_of(node.sdo[0x6041].raw) is State.QUICK_STOP_ACTIVE
            assert node.sdo[0x6077].raw == 0
        finally:
            net.disconnect()

        # a new daemon: it configures the drive, finds it quick-stopped, leaves it so
        n_new = len(decoded(rec))
        daemon2 = loader_rt("run", *bus_args, "--json", capture=True)
        daemons.append(daemon2)
        wait_for("2 s of the new daemon's SYNCs",
                 lambda: sum(1 for i, _ in decoded(rec)[n_new:] if i == 0x080) >= 64,
                 {"plant": plant, "daemon2": daemon2}, 40.0)
        states = _states(decoded(rec)[n_new:])
        assert states and set(states) == {State.QUICK_STOP_ACTIVE}
        summary = never_engaged(daemon2)
        assert any("configured: CST" in e["event"] for e in summary["events"])
    finally:
        for d in daemons:
            stop_process(d)
        stop_process(plant)
        rec.close()
