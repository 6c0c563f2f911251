"""What every loader link does with its bus, written once: a bounded drain per frame
(flood control) and an outbox sent at the frame instant (a failed send counted and
noted, never raised). The protocol's own meaning of a frame stays in its link
(:mod:`loader_rt.runtime.dbc_link`, :mod:`loader_rt.runtime.odrive_link`)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from loader_rt.bus import Bus, make_frame, make_remote_frame, recv_frame, send_frame
from loader_rt.errors import BusReceiveError, BusSendError
from loader_rt.messages import Axis
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.link import AxisReception, LinkNote


class FrameSink(Protocol):
    """``(arbitration_id, data, timestamp_s, is_rx, remote_dlc=None, fd=False,
    extended=False)``: a log writer or monitor tap; ``remote_dlc`` is the DLC of a
    remote (RTR) frame, None for data; ``fd`` a CAN FD frame with bit-rate switch,
    ``extended`` a 29-bit id (passed only when true: a plain four-argument sink sees
    every classic data frame)."""

    def __call__(self, arbitration_id: int, data: bytes, timestamp_s: float, is_rx: bool,
                 /, remote_dlc: int | None = None, fd: bool = False,
                 extended: bool = False) -> None: ...


class Inbox:
    """At most ``max_rx`` frames read per frame; the rest waits for the next one."""

    def __init__(self, max_rx: int, rx_errors: Counter[str]) -> None:
        self.max_rx = max_rx
        self.rx_errors = rx_errors
        self.flooded = False

    def drain(self, bus: Bus, handle: Callable[[Any], None], notes: list[LinkNote]) -> int:
        """Hand every pending frame of ``bus`` to ``handle`` (bounded); how many. A flood
        (the bound reached) is counted every frame and noted once per flood."""
        n, limit = 0, self.max_rx
        while n < limit:
            try:
                frame = recv_frame(bus, 0.0)
            except BusReceiveError:
                self.rx_errors["recv_failed"] += 1
                break
            if frame is None:
                break
            n += 1
            handle(frame)
        if n >= limit:
            self.rx_errors["flood_deferred"] += 1
            if not self.flooded:
                notes.append(LinkNote(LoopEventKind.RX_FLOOD, f"{n} frames"))
            self.flooded = True
        else:
            self.flooded = False
        return n


class Outbox:
    """Frames queued this frame, sent together at the next flush, stamped with the bus's
    clock (``wall_clock``; None: the loop's ``now``)."""

    def __init__(self, now: Callable[[], float], wall_clock: Callable[[], float] | None,
                 sink: FrameSink | None) -> None:
        self._now, self._wall_clock, self.sink = now, wall_clock, sink
        self._pending: list[tuple[int, bytes, int | None]] = []
        self.fd = False
        """Send CAN FD frames with bit-rate switch on extended ids (a moteus link's)."""
        self._notes: list[LinkNote] = []
        self.tx_failures = 0
        """Frames that could not be sent."""
        self.tx_fail_frames = 0
        """Consecutive flushes in which a send failed."""

    def add(self, arb_id: int, data: bytes, remote_dlc: int | None = None) -> None:
        """Queue a data frame (or, with ``remote_dlc``, a remote request of that length)."""
        self._pending.append((arb_id, data, remote_dlc))

    def flush(self, bus: Bus) -> list[LinkNote]:
        """Send everything queued on ``bus``; a full transmit queue (``BusSendError``)
        drops the frame, counts it and is noted once per run of failures. A transport
        that is gone (``BusClosedError``) propagates: it ends the run."""
        notes = self._notes
        notes.clear()
        if not self._pending:
            self.tx_fail_frames = 0  # a frame with nothing to send has no failed send
            return notes
        stamp = self._wall_clock() if self._wall_clock is not None else self._now()
        failed = False
        fd = self.fd
        for arb_id, data, remote in self._pending:
            frame = make_frame(arb_id, data, timestamp=stamp, fd=fd, extended=fd) \
                if remote is None else make_remote_frame(arb_id, remote, timestamp=stamp)
            try:
                send_frame(bus, frame)
            except BusSendError as err:
                self.tx_failures += 1
                if not failed and self.tx_fail_frames == 0:  # once per run of failures
                    notes.append(LinkNote(LoopEventKind.SEND_FAILED, str(err)))
                failed = True
                continue
            if self.sink is not None:  # (remote_dlc only for a remote frame: a plain
                # four-argument sink, e.g. a test's, sees every data frame)
                if fd:
                    self.sink(arb_id, data, stamp, False, fd=True, extended=True)
                elif remote is None:
                    self.sink(arb_id, data, stamp, False)
                else:
                    self.sink(arb_id, data, stamp, False, remote_dlc=remote)
        self._pending.clear()
        self.tx_fail_frames = self.tx_fail_frames + 1 if failed else 0
        return notes


class LinkCounters:
    """What every link exposes of its wire (a base of :class:`~loader_rt.runtime.link.
    LoaderLink` implementations): the reception records, the rx tallies, the outbox's
    send counters."""

    _axes: dict[Axis, AxisReception]
    _out: Outbox
    rx_errors: Counter[str]
    rx_info: Counter[str]

    @property
    def axes(self) -> Mapping[Axis, AxisReception]:
        return self._axes

    @property
    def tx_failures(self) -> int:
        return self._out.tx_failures

    @property
    def tx_fail_frames(self) -> int:
        return self._out.tx_fail_frames


__all__ = ["FrameSink", "Inbox", "LinkCounters", "Outbox"]
