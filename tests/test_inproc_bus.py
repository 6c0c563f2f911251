"""The zero-copy in-process bus against python-can's own ``virtual`` bus: the
same traffic gives the same frames (order, own-message rule, filters, channel,
is_rx, timestamps), and the simulated world gives the same run on both."""

from __future__ import annotations

import asyncio
import itertools
import threading
from collections.abc import Callable
from typing import Any

import can
import pytest

from loader_rt.bus import open_bus
from loader_rt.config import BusConfig, load_profile
from loader_rt.errors import BusError
from loader_rt.inproc_bus import INTERFACE, InProcBus
from loader_rt.runtime.daemon import Daemon, RunOptions

_ids = itertools.count()
BUSES = ("virtual", INTERFACE)


def _open(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    return can.Bus(interface=interface, channel=channel, ignore_config=True, **kwargs)


def _fields(msg: can.Message, channel: str) -> tuple[Any, ...]:
    return (msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id, msg.is_rx,
            msg.channel == channel, msg.is_fd, msg.is_remote_frame, msg.is_error_frame)


def _drain(bus: can.BusABC, sent: int, channel: str) -> list[tuple[Any, ...]]:
    # python-can's BusABC.recv(timeout=0) returns None when the frame it takes is
    # filtered out (the in-process bus goes on to the next one): poll once per frame
    return [_fields(m, channel) for _ in range(sent + 1)
            if (m := bus.recv(timeout=0.0)) is not None]


def _scenario(interface: str, *, own: bool, filters: list[dict[str, Any]] | None
              ) -> dict[str, list[Any]]:
    """Three buses on one channel exchange frames; what each one receives."""
    channel = f"inproc-test-{interface}"
    a = _open(interface, channel, receive_own_messages=own)
    b = _open(interface, channel, can_filters=filters)
    c = _open(interface, channel)
    try:
        for i in range(12):
            sender = (a, b, c)[i % 3]
            sender.send(can.Message(arbitration_id=0x100 + i, data=bytes([i] * (i % 9)),
                                    is_extended_id=i % 4 == 0))
        return {name: _drain(bus, 12, channel) for name, bus in (("a", a), ("b", b), ("c", c))}
    finally:
        for bus in (a, b, c):
            bus.shutdown()


@pytest.mark.parametrize("own", [False, True], ids=["no-own", "own"])
@pytest.mark.parametrize("filters", [
    None,
    [{"can_id": 0x104, "can_mask": 0x7FC}],
    [{"can_id": 0x100, "can_mask": 0x700, "extended": True}, {"can_id": 0x10B, "can_mask": 0x7FF}],
], ids=["no-filter", "mask", "extended+exact"])
def test_same_frames_as_virtual(own: bool, filters: list[dict[str, Any]] | None) -> None:
    virtual = _scenario("virtual", own=own, filters=filters)
    inproc = _scenario(INTERFACE, own=own, filters=filters)
    assert inproc == virtual
    # and the rules hold independently of python-can: order, own echo, filters
    ids_a = [f[0] for f in inproc["a"]]
    expected_a = [0x100 + i for i in range(12) if own or i % 3 != 0]
    assert ids_a == expected_a
    own_echo = [f for f in inproc["a"] if not f[4]]
    assert len(own_echo) == (4 if own else 0)
    assert all(f[5] for frames in inproc.values() for f in frames)  # channel = the bus's
    if filters is not None:
        ids_b = {f[0] for f in inproc["b"]}
        assert all(any((flt["can_id"] ^ i) & flt["can_mask"] == 0 for flt in filters) for i in ids_b)


def test_opened_by_open_bus_through_the_entry_point() -> None:
    cfg = BusConfig(interface=INTERFACE, channel=f"inproc-test-{next(_ids)}")
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        assert isinstance(a, InProcBus)
        a.send(can.Message(arbitration_id=0x10A, data=b"\x01\x02", is_extended_id=False))
        got = b.recv(timeout=0.0)
        assert got is not None and got.arbitration_id == 0x10A and bytes(got.data) == b"\x01\x02"
        assert a.recv(timeout=0.0) is None  # no own echo by default
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("interface", BUSES)
def test_timestamps_stamped_preserved_or_from_a_clock(interface: str) -> None:
    channel = f"inproc-test-{next(_ids)}"
    tx, rx_now = _open(interface, channel), _open(interface, channel)
    try:
        tx.send(can.Message(timestamp=12.5, arbitration_id=1, data=b"x"))
        got = rx_now.recv(timeout=0.0)
        assert got is not None and got.timestamp > 1e9  # time.time() at the send
    finally:
        tx.shutdown()
        rx_now.shutdown()
    channel = f"inproc-test-{next(_ids)}"
    tx, rx = _open(interface, channel, preserve_timestamps=True), _open(interface, channel)
    try:
        tx.send(can.Message(timestamp=12.5, arbitration_id=1, data=b"x"))
        got = rx.recv(timeout=0.0)
        assert got is not None and got.timestamp == 12.5
    finally:
        tx.shutdown()
        rx.shutdown()


def test_clock_stamps_and_sender_may_reuse_its_message() -> None:
    channel = f"inproc-test-{next(_ids)}"
    now = [3.25]
    tx = InProcBus(channel, clock=lambda: now[0])
    rx1, rx2 = InProcBus(channel), InProcBus(channel)
    try:
        msg = can.Message(timestamp=99.0, arbitration_id=7, data=b"\x01", is_extended_id=False)
        tx.send(msg)
        msg.data[0] = 0xFF  # the sender reuses its message: receivers keep what was sent
        now[0] = 4.0
        tx.send(msg)
        first = rx1.recv(timeout=0.0)
        assert first is not None and first.timestamp == 3.25 and bytes(first.data) == b"\x01"
        second = rx1.recv(timeout=0.0)
        assert second is not None and second.timestamp == 4.0 and bytes(second.data) == b"\xff"
        assert msg.timestamp == 99.0 and msg.channel is None  # the sender's frame is untouched
        assert rx2.pending == 2 and rx1.pending == 0
    finally:
        for bus in (tx, rx1, rx2):
            bus.shutdown()


@pytest.mark.parametrize("interface", BUSES)
def test_closed_bus_raises_and_leaves_the_channel(interface: str) -> None:
    channel = f"inproc-test-{next(_ids)}"
    a, b = _open(interface, channel), _open(interface, channel)
    b.shutdown()
    b.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError):
        b.send(can.Message(arbitration_id=1))
    with pytest.raises(can.CanOperationError):
        b.recv(timeout=0.0)
    a.send(can.Message(arbitration_id=1))  # nobody left to receive: fine
    a.shutdown()


def test_full_receive_queue_reaches_the_others_then_raises() -> None:
    channel = f"inproc-test-{next(_ids)}"
    tx = InProcBus(channel)
    small, big = InProcBus(channel, rx_queue_size=1), InProcBus(channel)
    try:
        tx.send(can.Message(arbitration_id=1))
        with pytest.raises(can.CanOperationError):
            tx.send(can.Message(arbitration_id=2))
        assert [m.arbitration_id for m in (big.recv(0), big.recv(0))] == [1, 2]
        assert small.recv(0).arbitration_id == 1 and small.recv(0) is None  # type: ignore[union-attr]
    finally:
        for bus in (tx, small, big):
            bus.shutdown()
    with pytest.raises(ValueError, match="rx_queue_size"):
        InProcBus(channel, rx_queue_size=-1)


def test_bad_arguments_through_open_bus_are_a_bus_error() -> None:
    with pytest.raises(BusError, match="loader-rt-inproc"):
        open_bus(BusConfig(interface=INTERFACE, channel="x", kwargs=(("rx_queue_size", -3),)))


def test_blocking_recv_is_woken_by_a_send_from_another_thread() -> None:
    channel = f"inproc-test-{next(_ids)}"
    tx, rx = InProcBus(channel), InProcBus(channel)
    got: list[can.Message | None] = []
    started = threading.Event()

    def reader() -> None:
        started.set()
        got.append(rx.recv(timeout=30.0))

    t = threading.Thread(target=reader)
    t.start()
    started.wait()
    tx.send(can.Message(arbitration_id=0x55))
    t.join(timeout=30.0)
    try:
        assert not t.is_alive()
        assert got and got[0] is not None and got[0].arbitration_id == 0x55
        assert rx.recv(timeout=0.001) is None  # times out on an empty queue
    finally:
        tx.shutdown()
        rx.shutdown()


def test_notifier_and_listener_work() -> None:
    channel = f"inproc-test-{next(_ids)}"
    tx, rx = InProcBus(channel), InProcBus(channel)
    reader = can.BufferedReader()
    notifier = can.Notifier(rx, [reader], timeout=0.01)
    try:
        for i in range(5):
            tx.send(can.Message(arbitration_id=i))
        got = [reader.get_message(timeout=30.0) for _ in range(5)]
        assert [m.arbitration_id for m in got if m is not None] == [0, 1, 2, 3, 4]
    finally:
        notifier.stop()
        tx.shutdown()
        rx.shutdown()


# ---------------------------------------------------------------------------- the world


def _summary(profile: str, interface: str, **kw: Any) -> dict[str, Any]:
    options = RunOptions(sim=True, simulated_clock=True, duration_s=2.0, pilot="step:20",
                         sim_interface=interface, **kw)
    summary = asyncio.run(Daemon(load_profile(profile), options, say=lambda t: None).run())
    for key in ("wake_latency_us", "compute_us"):  # wall-clock figures
        summary.pop(key)
    return summary


@pytest.mark.parametrize("profile", ["dms-pitch", "three-axis-1khz"])
def test_simulated_run_identical_on_both_buses(profile: str) -> None:
    inproc = _summary(profile, INTERFACE)
    virtual = _summary(profile, "virtual")
    assert inproc == virtual
    assert inproc["frames"] > 0 and inproc["axes"]["pitch"]["overshoot"] is not None


def test_simulated_mode_switch_identical_on_both_buses() -> None:
    run: Callable[[str], dict[str, Any]] = lambda i: _summary(  # noqa: E731
        "dms-pitch", i, switch_mode_at_s=1.5)
    assert run(INTERFACE) == run("virtual")
