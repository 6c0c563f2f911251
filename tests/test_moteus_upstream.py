"""The emulated moteus against the upstream client: ``moteus.Controller`` over
``moteus.PythonCan(interface="virtual", fd=True)`` (python-can's own virtual bus, CAN
FD), so the emulator is held to mjbots' client logic (its frames, its reply filter,
its parser), not only to our link: position commands with the query, a stop, a
watchdog expiry seen as mode 11, a fault."""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import moteus
import pytest
from moteus_bench import base

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.config import BusConfig, from_dict
from loader_rt.messages import Axis
from loader_rt.plant.moteus_node import EmulatedMoteus

_ids = itertools.count()
R = moteus.Register


class Device:
    """The emulated moteus on a python-can virtual FD bus, sampled on a thread at its
    own period (a device loop, as ``loader-rt plant`` runs it); ``skip_s`` moves its
    clock on (a watchdog expiry without waiting for it)."""

    def __init__(self, channel: str) -> None:
        self.bus = open_bus(BusConfig(interface="virtual", channel=channel, fd=True))
        self.node = EmulatedMoteus(from_dict(base()), self.bus)
        self.skip_s = 0.0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.node.sample(time.monotonic() - self._t0 + self.skip_s)
                time.sleep(self.node.period_s / 2)  # the device's own polling period
        except BaseException as err:  # surfaced by close()
            self.error = err

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        shutdown_bus(self.bus)
        if self.error is not None:
            raise self.error


@pytest.fixture
def device() -> Iterator[tuple[Device, str]]:
    channel = f"moteus-upstream-{next(_ids)}"
    dev = Device(channel)
    yield dev, channel
    dev.close()


def _client(channel: str) -> tuple[Any, Any]:
    transport = moteus.PythonCan(interface="virtual", channel=channel, fd=True)
    return transport, moteus.Controller(id=1, transport=transport)


def test_position_stop_and_fault_through_the_upstream_client(device: tuple[Device, str]) -> None:
    dev, channel = device
    ctrl = dev.node.controller(Axis.PITCH)

    async def session() -> None:
        transport, c = _client(channel)
        try:
            r = await c.set_position(position=0.0, velocity=0.0, kp_scale=0.5, kd_scale=0.25,
                                     feedforward_torque=0.2, maximum_torque=3.0,
                                     watchdog_timeout=math.nan, query=True)
            assert r.values[R.MODE] == int(moteus.Mode.POSITION)
            assert r.values[R.POSITION] == pytest.approx(ctrl.pos_rev(), abs=1e-3)
            assert r.values[R.VOLTAGE] == 24.0 and r.values[R.FAULT] == 0
            regs = ctrl.registers
            assert regs[0x023] == pytest.approx(0.5) and regs[0x024] == pytest.approx(0.25)
            assert regs[0x022] == pytest.approx(0.2) and ctrl.timeout_s == math.inf  # NaN: none
            # the law the controller renders: kp kp_scale (x0 - x) + ... + ff
            r = await c.query()
            expected = (1.0 * 0.5 * (0.0 - r.values[R.POSITION])
                        + 0.5 * 0.25 * (0.0 - r.values[R.VELOCITY]) + 0.2)
            assert r.values[R.TORQUE] == pytest.approx(expected, abs=2e-3)
            r = await c.set_stop(query=True)
            assert r.values[R.MODE] == int(moteus.Mode.STOPPED)
            assert (await c.query()).values[R.TORQUE] == 0.0
            dev.node.fail(Axis.PITCH, 33)
            r = await c.query()
            assert r.values[R.MODE] == int(moteus.Mode.FAULT) and r.values[R.FAULT] == 33
            r = await c.set_position(position=0.0, query=True)  # ignored while faulted
            assert r.values[R.MODE] == int(moteus.Mode.FAULT)
            r = await c.set_stop(query=True)
            assert r.values[R.MODE] == int(moteus.Mode.STOPPED) and r.values[R.FAULT] == 0
        finally:
            transport.close()

    asyncio.run(asyncio.wait_for(session(), 20))


def test_watchdog_expiry_is_mode_11_to_the_upstream_client(device: tuple[Device, str]) -> None:
    dev, channel = device

    async def session() -> None:
        transport, c = _client(channel)
        try:
            r = await c.set_position(position=math.nan, watchdog_timeout=0.05, query=True)
            assert r.values[R.MODE] == int(moteus.Mode.POSITION)
            dev.skip_s += 0.06  # the device's clock past the command's watchdog
            r = await c.query()
            assert r.values[R.MODE] == int(moteus.Mode.TIMEOUT)
            with pytest.raises(moteus.FaultError):  # the client's own reading of it
                await c.set_position_wait_complete(position=0.0, accel_limit=1.0)
            r = await c.set_stop(query=True)  # the one way out
            assert r.values[R.MODE] == int(moteus.Mode.STOPPED)
        finally:
            transport.close()

    asyncio.run(asyncio.wait_for(session(), 20))
