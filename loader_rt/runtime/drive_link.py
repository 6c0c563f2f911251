"""The frame skeleton the drive links share (ODrive, moteus, CiA 402): drain the bus
into the protocol's frame handler, then settle each axis's word; hand the notes over
once; flush the outbox. The protocol's meaning of a frame stays in its link."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from loader_rt.bus import Bus
from loader_rt.config import Profile
from loader_rt.runtime.link import AxisReception, LinkNote
from loader_rt.runtime.wire import FrameSink, Inbox, LinkCounters, Outbox


class DriveLink(LinkCounters):
    """A :class:`~loader_rt.runtime.link.LoaderLink` base for a drive per axis: it holds
    the bus, the clocks, the sink, the inbox and outbox, the per-axis reception records
    and the notes; the subclass gives :meth:`_units` (its per-axis records, each with
    ``rec``, an :class:`~loader_rt.runtime.link.AxisReception`), :meth:`_frame` and
    :meth:`_settle`."""

    def __init__(self, bus: Bus, profile: Profile, *, now: Callable[[], float],
                 wall_clock: Callable[[], float] | None, sink: FrameSink | None) -> None:
        self.bus, self.sink = bus, sink
        self._now, self._wall_clock = now, wall_clock
        self._timeout = profile.state_timeout_s
        self.rx_errors: Counter[str] = Counter()
        self.rx_info: Counter[str] = Counter()
        self._in = Inbox(profile.supervision.max_rx_frames_per_frame, self.rx_errors)
        self._out = Outbox(now, wall_clock, sink)
        self._axes = {a.axis: AxisReception() for a in profile.axes}
        self._notes: list[LinkNote] = []

    def _units(self) -> Iterable[Any]:
        raise NotImplementedError

    def _frame(self, frame: Any, now: float, wall: float | None) -> None:
        """One received frame (not an error frame): classify it, keep what it says."""
        raise NotImplementedError

    def _settle(self, unit: Any, now: float, wall: float | None) -> None:
        """After the drain: one axis's word (its state, freshness, faults)."""
        raise NotImplementedError

    def _take(self, frame: Any, now: float, wall: float | None) -> None:
        if frame.is_error_frame:  # no drive's word: counted
            self.rx_errors["error_frame"] += 1
            return
        self._frame(frame, now, wall)

    def take_notes(self) -> list[LinkNote]:
        """The notes gathered since the last call."""
        notes = list(self._notes)
        self._notes.clear()
        return notes

    def flush(self) -> Sequence[LinkNote]:
        return list(self._out.flush(self.bus))

    def receive(self, now_s: float) -> Sequence[LinkNote]:
        units = tuple(self._units())
        for unit in units:
            unit.rec.begin()
        wall = self._wall_clock() if self._wall_clock is not None else None
        self._in.drain(self.bus, lambda frame: self._take(frame, now_s, wall), self._notes)
        for unit in units:
            self._settle(unit, now_s, wall)
        return self.take_notes()


__all__ = ["DriveLink"]
