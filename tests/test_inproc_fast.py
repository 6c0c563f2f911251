"""The in-process bus's fast paths for the simulated world: ``send_data`` gives
every receiver the frame ``send(make_frame(...))`` gives, ``rx_ready`` says
exactly when ``recv(timeout=0)`` would do more than return ``None``, and
``discard_rx`` is receiving everything and ignoring it."""

from __future__ import annotations

import itertools
from typing import Any

import can
import pytest

from loader_rt.bus import make_frame
from loader_rt.inproc_bus import INTERFACE, InProcBus

_ids = itertools.count()


def _open(channel: str, **kwargs: Any) -> InProcBus:
    bus = can.Bus(interface=INTERFACE, channel=channel, ignore_config=True, **kwargs)
    assert isinstance(bus, InProcBus)
    return bus


def _every_field(msg: can.Message) -> dict[str, Any]:
    return {name: getattr(msg, name) for name in
            ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
             "is_error_frame", "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch",
             "error_state_indicator")}


def _received(kwargs: dict[str, Any], fast: bool, channel: str) -> list[list[dict[str, Any]]]:
    sender = _open(channel, **kwargs)
    plain = _open(channel)
    filtered = _open(channel, can_filters=[{"can_id": 0x120, "can_mask": 0x7F0}])
    small = _open(channel, rx_queue_size=3)
    buses = (sender, plain, filtered, small)
    try:
        for i in range(6):
            data, stamp = bytes(range(i, i + 8))[: 2 + i], 0.25 * i
            try:
                if fast:
                    sender.send_data(0x11E + i, data, stamp)
                else:
                    sender.send(make_frame(0x11E + i, data, timestamp=stamp))
            except can.CanOperationError:  # the small queue is full: the others got it
                pass
        out = []
        for bus in buses:
            got = []
            while (m := bus.recv(timeout=0)) is not None:
                f = _every_field(m)
                if not kwargs.get("preserve_timestamps"):
                    f["timestamp"] = None  # time.time() at the send
                got.append(f)
            out.append(got)
        return out
    finally:
        for bus in buses:
            bus.shutdown()


@pytest.mark.parametrize("kwargs", [{}, {"receive_own_messages": True},
                                    {"preserve_timestamps": True},
                                    {"clock": lambda: 42.0, "receive_own_messages": True}],
                         ids=["plain", "own", "sender-stamps", "clock"])
def test_send_data_delivers_what_send_of_make_frame_delivers(kwargs: dict[str, Any]) -> None:
    channel = f"inproc-fast-{next(_ids)}"
    fast, slow = _received(kwargs, True, channel), _received(kwargs, False, channel)
    assert fast == slow
    plain, filtered, small = slow[1], slow[2], slow[3]
    assert len(plain) == 6 and [f["arbitration_id"] for f in filtered] == [0x120, 0x121, 0x122, 0x123]
    assert len(small) == 3
    assert all(type(f["data"]) is bytearray for f in plain)


def test_rx_ready_and_discard_rx() -> None:
    channel = f"inproc-fast-{next(_ids)}"
    a, b = _open(channel), _open(channel)
    try:
        assert not b.rx_ready() and b.recv(timeout=0) is None
        a.send_data(0x10, b"\x01")
        a.send_data(0x11, b"\x02")
        assert b.rx_ready() and b.pending == 2
        assert b.discard_rx() == 2
        assert not b.rx_ready() and b.recv(timeout=0) is None
        a.send_data(0x12, b"\x03")
        assert b.rx_ready()
        got = b.recv(timeout=0)
        assert got is not None and got.arbitration_id == 0x12
        assert not b.rx_ready()
    finally:
        a.shutdown()
        b.shutdown()
    # a closed bus: recv raises, so rx_ready says "call recv" and discard_rx raises too
    assert b.rx_ready()
    with pytest.raises(can.CanOperationError):
        b.recv(timeout=0)
    with pytest.raises(can.CanOperationError):
        b.discard_rx()
    with pytest.raises(can.CanOperationError):
        b.send_data(0x10, b"")
