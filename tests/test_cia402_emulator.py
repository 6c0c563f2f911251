"""The emulated CiA 402 drive against upstream canopen as the other end: canopen's own
402 master (``BaseNode402``) drives it to OPERATION ENABLED in cyclic synchronous
torque, over SDO and over SYNC-latched PDOs it maps itself; the mapping the link
configures reads back through canopen's SDO client (``rpdo.read()``, ``tpdo.read()``);
the drive's refusals (a mapping, a rated torque, no drive) are one line before anything
engages."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import canopen
import pytest
from cia402_bench import Lockstep, inproc, profile

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.canopen_net import object_dictionary
from loader_rt.cia402.objects import RPDO1, TPDO1, TPDO2, MapEntry, State
from loader_rt.config import load_profile
from loader_rt.errors import DriveRefusedError
from loader_rt.messages import Axis
from loader_rt.plant.cia402_node import EmulatedCia402

PROFILE = load_profile("dms-pitch-cia402")


@contextmanager
def running(emu: EmulatedCia402, step: Callable[[float], None] | None = None) -> Iterator[None]:
    """The emulated drive sampled in real time on a thread (the upstream master's SDO
    and its PDO threads run in real time)."""
    stop = threading.Event()

    def run() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            (step or emu.sample)(time.monotonic() - t0)
            time.sleep(0.0005)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


@contextmanager
def upstream(channel: Any) -> Iterator[tuple[canopen.Network, Any]]:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.02  # (its thread's recv timeout: a quick disconnect)
    net.connect(interface="loader-rt-inproc", channel=channel)
    node = canopen.BaseNode402(1, object_dictionary(1))
    net.add_node(node)
    try:
        yield net, node
    finally:
        net.disconnect()


@pytest.fixture
def drive() -> Iterator[tuple[EmulatedCia402, Any]]:
    cfg = inproc("cia402-upstream")
    bus = open_bus(cfg)
    emu = EmulatedCia402(PROFILE, bus)
    yield emu, cfg.channel
    shutdown_bus(bus)


def test_canopen_402_master_enables_cst_over_sdo(drive: tuple[EmulatedCia402, Any]) -> None:
    emu, channel = drive
    with running(emu), upstream(channel) as (_, node):
        node.nmt.state = "PRE-OPERATIONAL"
        assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        node.sdo[0x6071].raw = 120
        assert node.sdo[0x6077].raw == 120
        node.state = "SWITCH ON DISABLED"
    axis = emu.drive(Axis.PITCH)
    assert axis.state is State.SWITCH_ON_DISABLED and axis.torque_permille() == 0


def test_canopen_402_master_enables_cst_over_sync_pdos(
        drive: tuple[EmulatedCia402, Any]) -> None:
    """The master maps RPDO1 (controlword, modes of operation, target torque) and TPDO1
    (statusword, modes display, torque actual) on SYNC itself, runs SYNC and the RPDO
    every 10 ms from its own threads: the drive latches on SYNC and answers on SYNC."""
    emu, channel = drive
    with running(emu), upstream(channel) as (net, node):
        node.nmt.state = "PRE-OPERATIONAL"
        node.rpdo.read()
        node.tpdo.read()
        rx, tx = node.rpdo[1], node.tpdo[1]
        for pdo, objects in ((rx, (0x6040, 0x6060, 0x6071)), (tx, (0x6041, 0x6061, 0x6077))):
            pdo.clear()
            for index in objects:
                pdo.add_variable(index)
            pdo.trans_type, pdo.enabled, pdo.cob_id = 1, True, pdo.predefined_cob_id
        for pdo in (node.rpdo[2], node.tpdo[2]):
            pdo.enabled, pdo.cob_id = False, pdo.predefined_cob_id
        node.rpdo.save()
        node.tpdo.save()
        node.setup_402_state_machine(read_pdos=False)
        net.sync.start(0.01)
        rx.start(0.01)
        try:
            node.nmt.state = "OPERATIONAL"
            assert tx.wait_for_reception(1.0) is not None
            node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
            node.state = "OPERATION ENABLED"
            rx["Target torque"].raw = -250
            for _ in range(3):  # latched on a SYNC, then answered on the next
                tx.wait_for_reception(1.0)
            assert node.tpdo_values[0x6077] == -250 and node.tpdo_values[0x6061] == 10
            assert node.state == "OPERATION ENABLED"
        finally:
            rx.stop()
            net.sync.stop()
    assert emu.drive(Axis.PITCH).target_permille == -250


def test_link_mapping_reads_back_through_canopens_sdo_client() -> None:
    bench = Lockstep()
    try:
        assert bench.link.started
        # read by a second, plain upstream client while the drive answers on a thread
        with running(bench.drive, lambda t: bench.drive.serve()), \
                upstream(bench.channel) as (_, node):
            node.rpdo.read()
            node.tpdo.read()
            maps = {name: (pdo.enabled, pdo.trans_type, pdo.cob_id,
                           tuple(MapEntry(v.index, v.subindex, v.length) for v in pdo.map))
                    for name, pdo in (("R1", node.rpdo[1]), ("R2", node.rpdo[2]),
                                      ("T1", node.tpdo[1]), ("T2", node.tpdo[2]))}
            assert maps == {"R1": (True, 1, 0x201, RPDO1), "R2": (False, 1, 0x301, ()),
                            "T1": (True, 1, 0x181, TPDO1), "T2": (True, 1, 0x281, TPDO2)}
            assert node.sdo[0x1016][1].raw == 127 << 16 | 100  # the host's heartbeat, 100 ms
            assert node.sdo[0x6007].raw == 3 and node.sdo[0x1017].raw == 10  # quick stop
            assert node.sdo[0x6072].raw == 3000 and node.sdo[0x6061].raw == 10
    finally:
        bench.close()


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"refuse_mapping": {0x6077}}, "refused the TPDO2 mapping (0x606C velocity actual value, "
     "0x6077 torque actual value): SDO abort: Code 0x06040041, Object cannot be mapped"),
    ({"rated_torque_mnm": {Axis.PITCH: 1000}}, "0x6076 motor rated torque is 1000 mNm"),
], ids=["mapping", "rated-torque"])
def test_a_drive_that_refuses_is_one_line_before_anything_engages(
        kwargs: dict[str, Any], needle: str) -> None:
    with pytest.raises(DriveRefusedError) as err:
        Lockstep(**kwargs)
    text = str(err.value)
    assert text.startswith("drive pitch (node 1) refused") and "\n" not in text
    assert needle in text, text


def test_no_drive_on_the_bus_is_one_line() -> None:
    from loader_rt.runtime.links import open_link

    cfg = inproc("cia402-nobody")
    bus = open_bus(cfg)
    try:
        with pytest.raises(DriveRefusedError, match=r"no SDO answer .* node id 1"):
            open_link(profile(), bus, now=time.monotonic)
    finally:
        shutdown_bus(bus)


def test_no_drive_is_one_line_from_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    """``loader-rt run`` on a bus with no drive: one stderr line, exit 2 (canopen's own
    log records of the timeout do not reach stderr)."""
    from loader_rt.cli import main

    assert main(["run", "--profile", "dms-pitch-cia402", "-i", "virtual", "-c",
                 "c402-nobody", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "refused a read of 0x1000 device type" in err, err
