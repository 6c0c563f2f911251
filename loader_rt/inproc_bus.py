"""A zero-copy, thread-free in-process CAN bus for the simulated world.

python-can's ``virtual`` bus deep-copies every frame once per receiver and
goes through a locked ``queue.Queue`` for every send and every poll: in a
lockstep simulation that is a third of the frame loop. :class:`InProcBus` is a
:class:`can.BusABC` with the ``virtual`` bus's semantics that matter here,
registered as the python-can interface ``loader-rt-inproc`` (entry point group
``can.interface``), so ``can.Bus(interface="loader-rt-inproc", channel=...)``
and :func:`loader_rt.bus.open_bus` open it like any other bus:

- every bus on the same channel (a hashable name, per process) receives every
  frame sent on it, in send order; the sender only with ``receive_own_messages``;
- a received frame carries ``channel`` = the channel name, ``is_rx`` (``False`` on
  the sender's own echo) and ``timestamp``: ``time.time()`` at the send, like
  ``virtual``, or the sender's own timestamp with ``preserve_timestamps=True``
  (a simulated clock that stamps its frames), or ``clock()`` when a clock callable
  is given;
- receive filters (``can_filters`` / :meth:`set_filters`) are python-can's own
  (:meth:`~can.BusABC._matches_filters`), applied as a hardware or kernel filter
  would be: when a frame is delivered, so a filtered-out frame never reaches the
  queue (and, unlike ``BusABC.recv`` on ``virtual``, ``recv(timeout=0)`` does not
  return ``None`` while matching frames are queued); new filters apply to frames
  sent after the change;
- ``rx_queue_size`` > 0 bounds each receive queue; a send that finds a full
  queue still reaches the others and then raises ``CanOperationError``, as
  ``virtual`` does;
- a closed bus raises ``CanOperationError`` on send and receive;
- CAN FD as a controller in FD mode carries it: a bus opened with ``fd=True``
  sends FD frames (``is_fd``, ``bitrate_switch``, extended ids, the FD data
  lengths 12..64), one opened without refuses an FD frame (``CanOperationError``,
  as a classic controller cannot send one), and an FD frame whose length is not
  one of FD's (:data:`loader_rt.fd.FD_LENGTHS`) is refused on any bus.

Zero copy: a send makes *one* shallow frame (own ``data`` bytearray, so the
sender may reuse its message) shared by all receivers, instead of one deep copy
per receiver; receivers must treat it as read-only (python-can's users do).

No threads: queues are ``collections.deque`` (append/popleft are atomic under
the GIL) and ``recv(timeout=0)`` never takes a lock. A ``recv`` with a timeout
waits on a per-channel condition that a send notifies only when somebody is
waiting, so a python-can ``Notifier`` thread or a python-can-remote server still
works.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any

import can
from can import BusABC, CanOperationError, Message
from can.bus import CanProtocol

from loader_rt.fd import FD_LENGTHS

__all__ = ["INTERFACE", "InProcBus"]

_FD_LENGTHS = frozenset(FD_LENGTHS)

INTERFACE = "loader-rt-inproc"
"""The python-can interface name (see ``[project.entry-points."can.interface"]``)."""


class _Channel:
    __slots__ = ("cond", "members", "name", "waiting")

    def __init__(self, name: Hashable) -> None:
        self.name = name
        self.members: tuple[InProcBus, ...] = ()
        self.cond = threading.Condition(threading.Lock())
        self.waiting = 0


_channels: dict[Hashable, _Channel] = {}
_channels_lock = threading.Lock()

_new_message = Message.__new__


def _frame(msg: Message, timestamp: float, channel: Any, is_rx: bool) -> Message:
    """A shallow copy of ``msg`` as received (same fields, own data bytearray)."""
    m = _new_message(Message)
    m.timestamp = timestamp
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = channel
    m.dlc = msg.dlc
    m.data = bytearray(msg.data)
    m.is_fd = msg.is_fd
    m.is_rx = is_rx
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    return m


def _data_frame(msg: tuple[int, bytes], timestamp: float, channel: Any, is_rx: bool) -> Message:
    """:func:`_frame` of ``make_frame(arbitration_id, data)`` (a classic standard frame)."""
    arbitration_id, data = msg
    m = _new_message(Message)
    m.timestamp = timestamp
    m.arbitration_id = arbitration_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = channel
    m.dlc = len(data)
    m.data = bytearray(data)
    m.is_fd = False
    m.is_rx = is_rx
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


class InProcBus(BusABC):
    """An in-process bus on ``channel`` (see the module docstring).

    Parameters
    ----------
    channel
        Any hashable name; buses of this process on the same name see each other.
    receive_own_messages
        Also deliver a bus's own frames to itself (``is_rx=False``).
    rx_queue_size
        Capacity of this bus's receive queue; 0 = unbounded.
    preserve_timestamps
        Keep the sender's ``timestamp`` instead of stamping ``time.time()``.
    clock
        Stamp received frames with ``clock()`` (e.g. a simulated clock's ``now``);
        overrides ``preserve_timestamps``.
    can_filters
        python-can receive filters.
    protocol
        Reported by :attr:`protocol` (does not change the operation).
    """

    def __init__(
        self,
        channel: Hashable = "channel-0",
        receive_own_messages: bool = False,
        rx_queue_size: int = 0,
        preserve_timestamps: bool = False,
        clock: Callable[[], float] | None = None,
        can_filters: can.typechecking.CanFilters | None = None,
        protocol: CanProtocol | None = None,
        fd: bool = False,
        **kwargs: Any,
    ) -> None:
        if rx_queue_size < 0:
            raise ValueError(f"rx_queue_size must be >= 0, got {rx_queue_size}")
        self.channel_id = channel
        self.channel_info = f"loader-rt in-process bus channel {channel}"
        self.receive_own_messages = bool(receive_own_messages)
        self.preserve_timestamps = bool(preserve_timestamps)
        self._clock = clock
        self.fd = bool(fd)
        self._can_protocol = protocol if protocol is not None else (
            CanProtocol.CAN_FD if self.fd else CanProtocol.CAN_20)
        self._capacity = int(rx_queue_size)
        self._rx: deque[Message] = deque()
        self._open = True
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)  # type: ignore[arg-type]
        with _channels_lock:
            chan = _channels.get(channel)
            if chan is None:
                chan = _channels[channel] = _Channel(channel)
            chan.members = (*chan.members, self)
        self._channel = chan

    # ------------------------------------------------------------------ send

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel (and to this one with
        ``receive_own_messages``); ``timeout`` is accepted and unused (never blocks)."""
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        if msg.is_fd:
            if not self.fd:
                raise CanOperationError(f"a CAN FD frame (0x{msg.arbitration_id:x}) on bus "
                                        f"{self.channel_id!r}, opened without fd=True")
            if len(msg.data) not in _FD_LENGTHS:
                raise CanOperationError(f"a CAN FD frame has no length {len(msg.data)} (one of "
                                        f"{sorted(_FD_LENGTHS)})")
        self._deliver(msg, self._stamp(msg.timestamp), _frame)

    def send_data(self, arbitration_id: int, data: bytes, timestamp: float = 0.0) -> None:
        """``send(make_frame(arbitration_id, data, timestamp=timestamp))`` without the
        intermediate message: a classic frame, standard id, ``dlc = len(data)``.

        The receivers get exactly the frames :meth:`send` would give them (same fields,
        same stamps, same filters and queue limits); a sender's fast path.
        """
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        self._deliver((arbitration_id, data), self._stamp(timestamp), _data_frame)

    def _stamp(self, sender_stamp: float) -> float:
        if self._clock is not None:
            return self._clock()
        if self.preserve_timestamps:
            return sender_stamp
        return time.time()

    def _deliver(self, msg: Any, stamp: float,
                 make: Callable[[Any, float, Any, bool], Message]) -> None:
        chan = self._channel
        name = chan.name
        shared: Message | None = None
        full = False
        for member in chan.members:
            if member is self:
                if not self.receive_own_messages:
                    continue
                frame = make(msg, stamp, name, False)
            else:
                if shared is None:
                    shared = make(msg, stamp, name, True)
                frame = shared
            if member._filters is not None and not member._matches_filters(frame):
                continue
            rx = member._rx
            if member._capacity and len(rx) >= member._capacity:
                full = True
                continue
            rx.append(frame)
        if chan.waiting:
            with chan.cond:
                chan.cond.notify_all()
        if full:
            raise CanOperationError("Could not send message to one or more recipients")

    def discard_rx(self) -> int:
        """Drop every queued frame (what receiving them all and ignoring them does);
        the number dropped. Raises on a closed bus, as :meth:`recv` does."""
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        n = len(self._rx)
        self._rx.clear()
        return n

    # ------------------------------------------------------------------ receive

    def recv(self, timeout: float | None = None) -> Message | None:
        """The next frame that passes the filters; ``None`` after ``timeout`` seconds
        (``0``: only what is already queued, ``None``: wait for one)."""
        rx = self._rx
        deadline: float | None = None
        while True:
            if not self._open:
                raise CanOperationError("Cannot operate on a closed bus")
            if rx:
                try:
                    return rx.popleft()
                except IndexError:  # another thread received it first
                    continue
            left: float | None = None
            if timeout is not None:
                if deadline is None:
                    if timeout <= 0:
                        return None
                    deadline = time.monotonic() + timeout
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
            if not self._wait(left):
                return None

    def _wait(self, timeout: float | None) -> bool:
        """Block until this bus's queue is non-empty or the bus closes (True), or
        ``timeout`` seconds pass (False)."""
        chan = self._channel
        deadline = None if timeout is None else time.monotonic() + timeout
        with chan.cond:
            chan.waiting += 1
            try:
                while not self._rx and self._open:
                    if deadline is None:
                        chan.cond.wait()
                        continue
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return False
                    chan.cond.wait(left)
            finally:
                chan.waiting -= 1
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        # BusABC.recv is overridden; kept for callers of the protected hook.
        msg = self.recv(timeout)
        return msg, True

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # filters are applied on delivery (see send): nothing to set up
        pass

    # ------------------------------------------------------------------ life cycle

    def rx_ready(self) -> bool:
        """True if ``recv(timeout=0)`` would do more than return ``None``: a frame is
        queued, or the bus is closed (``recv`` raises). A poller's cheap test."""
        return bool(self._rx) or not self._open

    @property
    def pending(self) -> int:
        """Frames queued for this bus and not yet received."""
        return len(self._rx)

    def flush_tx_buffer(self) -> None:
        """Nothing to flush: a send delivers at once."""

    def shutdown(self) -> None:
        """Leave the channel (idempotent); queued frames are dropped."""
        super().shutdown()
        if not self._open:
            return
        self._open = False
        chan = self._channel
        with _channels_lock:
            chan.members = tuple(m for m in chan.members if m is not self)
            if not chan.members and _channels.get(chan.name) is chan:
                del _channels[chan.name]
        self._rx.clear()
        with chan.cond:
            chan.cond.notify_all()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        with _channels_lock:
            names = list(_channels)
        return [{"interface": INTERFACE, "channel": name} for name in names]  # type: ignore[typeddict-item]
