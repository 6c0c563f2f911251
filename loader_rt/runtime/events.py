"""The run's events: typed, stamped with the loop's clock, kept in a bounded log.

One :class:`EventLog` per run, made by whoever runs the loop (the daemon) and
handed to it: the loop's stages, the supervision and the daemon's own
happenings (a log failure, the bus lost, READY) all land in the same log,
which the report and the metrics read. Nobody writes into another's state.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

from loader_rt.feel.supervision import EventKind
from loader_rt.flight.link import LinkEventKind
from loader_rt.messages import Axis


class LoopEventKind(enum.Enum):
    """Events of the loop and the daemon that are not one axis's supervision."""

    STOP_REQUESTED = "stop requested: fading out"
    FOREIGN_TIMING = "second sender on a feel-computer broadcast (FeelTiming, FeelConfig)"
    RX_FLOOD = "receive budget exhausted: frames left for the next frame"
    READY = "engaged: READY"
    SEND_FAILED = "CAN send failed"
    LOG_FAILED = "log write failed: logging disabled"
    BUS_LOST = "CAN bus lost"
    SIGNAL = "signal"
    LAW_SWITCH = "force law switch"
    DRIVE = "drive"
    """What a drive behind the link said or was found to be (ODrive: firmware, watchdog
    read-back, errors by name, a refusal to engage)."""


@dataclass(frozen=True, slots=True)
class LoopEvent:
    """One event, stamped with the loop's clock (typed; text is for the view)."""

    t_s: float
    kind: EventKind | LoopEventKind | LinkEventKind
    axis: Axis | None = None
    detail: str = ""

    @property
    def text(self) -> str:
        body = f"{self.kind.value}: {self.detail}" if self.detail else self.kind.value
        return f"{self.axis.label}: {body}" if self.axis is not None else body


class EventLog:
    """The newest ``capacity`` events; older ones are dropped and counted."""

    def __init__(self, capacity: int = 10_000) -> None:
        self._events: deque[LoopEvent] = deque(maxlen=capacity)
        self.dropped = 0

    def add(self, event: LoopEvent) -> None:
        if len(self._events) == self._events.maxlen:
            self.dropped += 1
        self._events.append(event)

    def __iter__(self) -> Iterator[LoopEvent]:
        return iter(self._events)

    def __len__(self) -> int:
        return len(self._events)

    def kinds(self) -> list[EventKind | LoopEventKind | LinkEventKind]:
        return [e.kind for e in self._events]

    def first(self, kind: EventKind | LoopEventKind | LinkEventKind) -> LoopEvent | None:
        return next((e for e in self._events if e.kind is kind), None)


__all__ = ["EventLog", "LoopEvent", "LoopEventKind"]
