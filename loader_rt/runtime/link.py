"""The wire seam: the one interface between the frame loop and a loader.

The loop never sees a frame. It hands the link protocol-neutral values and gets
protocol-neutral values back:

* **in** (:meth:`LoaderLink.receive`, once a frame): per axis an
  :class:`AxisReception`: the newest usable state (a
  :class:`~loader_rt.messages.LoaderState`: position, velocity, force, the loader's
  engaged/mode/fault word), when it was taken, the times of every frame on its
  state stream (the word checks' rate evidence), whether a second sender was seen,
  and the integrity verdict of the protocol's own protection (E2E where it has
  one; a protocol without E2E reports ``integrity_ok`` and rests on freshness and
  rates alone);
* **out** (:meth:`LoaderLink.command`, per axis per frame): an
  :class:`AxisCommand` (the law ``K x + b x' + F`` or a force, its centre, the
  control request and mode). The link decides what goes on the wire and when (a
  per-command watchdog's refresh, on-change sends, a drive's gain pair): it
  returns False when it held the command back, so the loader keeps rendering the
  last one;
* the host's own broadcasts (:meth:`LoaderLink.publish`: a heartbeat, the frame
  rate's announcement), due per the link's rate plan, then everything queued goes
  out (:meth:`LoaderLink.flush`), classic or FD frames as the protocol needs.

Stages return values: :class:`LinkNote` s for the run's event log, never a call
back into the loop. The project's DBC is the first implementation
(:class:`loader_rt.runtime.dbc_link.DbcLink`).
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from loader_rt.feel.supervision import Law
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.timing import FrameStats


class AxisCommand(NamedTuple):
    """One axis's command this frame, in the loop's terms (no wire format; a NamedTuple,
    as the supervision's ``Inputs``: one is built per axis every frame)."""

    axis: Axis
    mode: CommandMode
    law: Law
    """The law streamed (NONE: no law command this frame, e.g. waiting or stopped)."""
    k_n_per_m: float
    b_n_s_per_m: float
    f_n: float
    """``F`` of ``K x + b x' + F`` (``-K x0`` folded in); the force of a legacy command."""
    centre_m: float
    """``x0`` of the gradient law (travels apart from K, b on the project's DBC)."""
    control: ControlRequest | None
    """ENGAGE/DISENGAGE/REARM this frame, or None (the link refreshes NONE as due)."""
    blend: bool
    """A transition starts this frame: every part of the law goes out at once."""


class HostStatus(NamedTuple):
    """What the host announces about itself (the project DBC's FeelConfig/FeelTiming;
    built every frame)."""

    frame: int
    """Frames run so far (the decimation's count)."""
    tick_index: int
    """The scheduler's grid index of this frame (FeelTiming's counter)."""
    period_s: float
    mode: CommandMode
    axes: frozenset[Axis]
    state_period_s: float
    stats: FrameStats


@dataclass(frozen=True, slots=True)
class LinkNote:
    """Something the link saw that belongs in the run's event log."""

    kind: LoopEventKind
    detail: str = ""


@dataclass(slots=True)
class AxisReception:
    """What one axis's state stream brought this frame, and its running counters."""

    state: LoaderState | None = None
    """The newest usable state received this frame (None: none new)."""
    state_time_s: float | None = None
    """When it was taken, on the loop's clock (corrected by the bus stamp's age)."""
    frame_times_s: list[float] = field(default_factory=list)
    """Every frame on the axis's state stream this frame (the state-rate check)."""
    foreign: bool = False
    """A frame from a second sender on one of this axis's ids this frame."""
    integrity_ok: bool = True
    """The protocol's own protection is satisfied (always True without one)."""
    integrity_failures: int = 0
    """Failures behind a bad verdict (for the event's detail)."""
    foreign_count: int = 0
    stale_count: int = 0
    superseded_count: int = 0
    consecutive_errors: int = 0
    breaks: deque[float] = field(default_factory=deque)
    """Times of the latest sequence breaks of an alive counter."""

    def begin(self) -> None:
        """A new frame: nothing received yet."""
        self.state = self.state_time_s = None
        self.frame_times_s.clear()
        self.foreign = False


class LoaderLink(Protocol):
    """The loop's one interface to a loader (see the module docstring)."""

    rx_errors: Counter[str]
    """Rejected or unusable frames by kind (malformed, foreign, stale, flood ...)."""
    rx_info: Counter[str]
    """Valid frames not used (re-synchronising, superseded)."""
    @property
    def tx_failures(self) -> int:
        """Frames that could not be sent."""
        ...

    @property
    def tx_fail_frames(self) -> int:
        """Consecutive flushes in which a send failed."""
        ...

    @property
    def axes(self) -> Mapping[Axis, AxisReception]:
        """The reception record of every loaded axis (updated by :meth:`receive`)."""
        ...

    def publish(self, status: HostStatus) -> Sequence[LinkNote]:
        """Queue the host broadcasts due this frame, then send everything queued."""
        ...

    def receive(self, now_s: float) -> Sequence[LinkNote]:
        """Drain what arrived (bounded), fill :attr:`axes`; notes for the event log."""
        ...

    def command(self, frame: int, cmd: AxisCommand) -> bool:
        """Queue ``cmd``'s frames as due; False if the law was held back (unchanged
        on the wire, or inside its minimum period: the loader keeps the last one)."""
        ...

    def flush(self) -> Sequence[LinkNote]:
        """Send everything queued now; a failed send is counted and noted, never raised
        (a transport that is gone, ``BusClosedError``, ends the run)."""
        ...

    def announce_stopped(self, status: HostStatus) -> Sequence[LinkNote]:
        """Say the host stopped on purpose (after the last frame of a clean stop)."""
        ...


__all__ = ["AxisCommand", "AxisReception", "HostStatus", "LinkNote", "LoaderLink"]
