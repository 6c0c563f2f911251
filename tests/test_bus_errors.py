"""python-can errors become the project's error root (loader_rt.bus helpers).

Real python-can buses: a BusABC subclass whose backend methods raise what real
backends raise (socketcan's CanOperationError with ENOBUFS, a dead socket), and
python-can-remote across processes with its server stopped.
"""

from __future__ import annotations

import contextlib
import errno
import time
from typing import Any

import can
import pytest
from conftest import RemoteServer

from loader_rt.bus import make_frame, open_bus, recv_frame, send_frame, shutdown_bus
from loader_rt.config import BusConfig
from loader_rt.errors import (
    BusClosedError,
    BusError,
    BusReceiveError,
    BusSendError,
    LoaderError,
)


class FailingBus(can.BusABC):
    """A python-can bus whose send/recv/shutdown raise the given exceptions."""

    def __init__(self, *, send: BaseException | None = None, recv: BaseException | None = None,
                 shutdown: BaseException | None = None, **kwargs: Any) -> None:
        super().__init__(channel="failing", **kwargs)
        self.channel_info = "failing test bus"
        self._send_err, self._recv_err, self._shutdown_err = send, recv, shutdown
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._send_err is not None:
            raise self._send_err
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._recv_err is not None:
            raise self._recv_err
        return None, False

    def shutdown(self) -> None:
        if self._shutdown_err is not None:
            err, self._shutdown_err = self._shutdown_err, None
            raise err
        super().shutdown()


FRAME = make_frame(0x100, b"\x01\x02")

SEND_CASES = [
    (can.CanOperationError("Failed to transmit: No buffer space available",
                           error_code=errno.ENOBUFS), BusSendError),
    (can.CanTimeoutError("Transmit buffer full"), BusSendError),
    (can.CanOperationError("Failed to transmit: Network is down", error_code=errno.ENETDOWN),
     BusClosedError),
    (BrokenPipeError(errno.EPIPE, "Broken pipe"), BusClosedError),
    (ConnectionResetError(errno.ECONNRESET, "Connection reset by peer"), BusClosedError),
    (OSError(errno.ENODEV, "No such device"), BusClosedError),
]


@pytest.mark.parametrize(("raised", "expected"), SEND_CASES,
                         ids=["enobufs", "timeout", "enetdown", "epipe", "reset", "enodev"])
def test_send_errors_are_wrapped(raised: BaseException, expected: type[BusError]) -> None:
    bus = FailingBus(send=raised)
    try:
        with pytest.raises(expected) as info:
            send_frame(bus, FRAME)
        assert isinstance(info.value, LoaderError) and isinstance(info.value, OSError)
        assert info.value.__cause__ is raised
        assert "\n" not in str(info.value)
        if expected is BusSendError:
            assert "0x100" in str(info.value)
    finally:
        shutdown_bus(bus)


def test_closed_error_is_also_a_connection_error() -> None:
    bus = FailingBus(send=BrokenPipeError(errno.EPIPE, "Broken pipe"))
    try:
        with pytest.raises(ConnectionError):
            send_frame(bus, FRAME)
    finally:
        shutdown_bus(bus)


@pytest.mark.parametrize(("raised", "expected"), [
    (can.CanOperationError("Error receiving: Network is down", error_code=errno.ENETDOWN),
     BusClosedError),
    (can.CanOperationError("Error receiving: Bad message", error_code=errno.EBADMSG),
     BusReceiveError),
    (ValueError("I/O operation on closed socket"), BusClosedError),
], ids=["enetdown", "ebadmsg", "closed-socket"])
def test_recv_errors_are_wrapped(raised: BaseException, expected: type[BusError]) -> None:
    bus = FailingBus(recv=raised)
    try:
        with pytest.raises(expected):
            recv_frame(bus, 0.0)
    finally:
        shutdown_bus(bus)


def test_recv_returns_none_on_timeout_and_frames_otherwise() -> None:
    cfg = BusConfig(interface="virtual", channel=f"test-bus-errors-{time.monotonic_ns()}")
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        assert recv_frame(b, 0.0) is None
        send_frame(a, FRAME)
        got = recv_frame(b, 1.0)
        assert got is not None and got.arbitration_id == 0x100 and bytes(got.data) == b"\x01\x02"
    finally:
        shutdown_bus(a)
        shutdown_bus(b)


def test_shutdown_error_is_wrapped_and_the_bus_counts_as_shut_down() -> None:
    bus = FailingBus(shutdown=OSError(errno.EIO, "Input/output error"))
    with pytest.raises(BusError, match="shutdown failed"):
        shutdown_bus(bus)
    # python-can's own bookkeeping says shut down: no warning at garbage collection,
    # and using the bus now is reported as a closed transport
    assert bus._is_shutdown
    bus._send_err = can.CanOperationError("bus is shut down")  # no errno: not 'gone' by itself
    with pytest.raises(BusClosedError):
        send_frame(bus, FRAME)


def test_a_stopped_remote_server_is_a_closed_bus(can_remote_server: RemoteServer) -> None:
    """python-can-remote across processes: stop the server, every call says 'closed'."""
    bus = open_bus(BusConfig(interface="remote", channel=can_remote_server.url))
    try:
        send_frame(bus, FRAME)  # the transport works
        can_remote_server.stop()
        # recv sees the closed websocket at once; a send may land in the socket buffer
        # for a while before the kernel reports the dead peer
        with pytest.raises(BusClosedError):
            for _ in range(200):
                recv_frame(bus, 0.05)
        with pytest.raises(BusClosedError):
            for _ in range(200):
                send_frame(bus, FRAME)
                time.sleep(0.01)  # let the peer's reset arrive (not waiting for a result)
    finally:
        # a dead transport may fail to shut down: that is what the helper reports
        with contextlib.suppress(BusError):
            shutdown_bus(bus)
