"""The project's DBC behind the wire seam (:class:`loader_rt.runtime.link.LoaderLink`).

**Receive** (once a frame): at most ``max_rx_frames_per_frame`` frames are read
(flood control); each ``LoaderState`` goes through the codec's E2E Profile 1
receiver of its id, states older than the state timeout (by the bus's reception
stamp, where it has one) are dropped as stale, and only the newest usable state of
each axis is kept (the rest of a backlog is counted as superseded). A frame on an
id only this node transmits is a second sender. A state id's P01 receive cycle is
its state period: ``no_new_data`` only after a whole state period without a frame.
``state_e2e_failure_limit`` consecutive failures, or ``sequence_break_limit`` breaks of
the alive-counter sequence within :data:`SEQUENCE_WINDOW_S`, make the integrity verdict
bad (both in ``[supervision]``).

**Send** (the rate plan, :class:`loader_rt.rates.RatePlan`): ``FeelConfig`` and
``FeelTiming`` at their decimated cycle; ``GradientCmd`` when its encoding changes,
at most every ``gradient_min_period_s``, at least every ``gradient_refresh_s`` (the
loader's command watchdog), and at once for a new law or a blend;
``GradientCentre`` and a ``Control`` NONE refresh at their decimated cycle. A frame
that cannot be sent is dropped and counted; it never raises into the loop.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from loader_rt.bus import Bus
from loader_rt.codec import E2E_FAILURE_KINDS, Codec
from loader_rt.feel.supervision import Law
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)
from loader_rt.rates import RatePlan
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.link import AxisCommand, AxisReception, HostStatus, LinkNote
from loader_rt.runtime.wire import FrameSink, Inbox, LinkCounters, Outbox

SEQUENCE_WINDOW_S = 1.0
"""``sequence_break_limit`` breaks of a state id's alive-counter sequence within this
window make its E2E verdict bad, even with good frames in between (a genuine loader
loses a frame now and then; a replay or a second sender breaks the sequence every
frame)."""

RX_ERROR_KINDS = ("foreign", "stale", "flood_deferred", "error_frame", "remote_frame",
                  "recv_failed")
"""Keys of :attr:`DbcLink.rx_errors` besides the codec's ``REJECT_KINDS`` (the metrics
export each from zero)."""

RX_UNUSED_KINDS = ("syncing", "superseded")
"""Keys of :attr:`DbcLink.rx_info`: valid frames not used."""

_TX_KINDS = (ForceCommand, GradientCommand, CentreCommand, ControlCommand)

class _StateStream:
    """One axis's state id as received this frame (the newest usable state, the P01
    verdicts) beside the axis's reception record."""

    __slots__ = ("arb_id", "missing", "newest", "rec", "seen")

    def __init__(self, arb_id: int, rec: AxisReception) -> None:
        self.arb_id = arb_id
        self.rec = rec
        self.newest: tuple[LoaderState, float] | None = None
        self.seen = False
        self.missing = 0


class _GradientStream:
    """One axis's GradientCmd on change: what was sent, and when it is due again."""

    __slots__ = ("frames_since", "law", "q", "quant", "raw", "sends", "sent", "skipped")

    def __init__(self, quant: tuple[Callable[[float], float], ...]) -> None:
        self.quant = quant
        self.sent: tuple[float, float, float] | None = None
        """The quantised (K, b, F_ff) of the last GradientCmd sent (None: next at once)."""
        self.law: Law | None = None
        """The law of the last GradientCmd sent (a change of law is sent at once)."""
        self.raw: tuple[float, float, float] | None = None
        self.q: tuple[float, float, float] | None = None
        """The last (K, b, F_ff) quantised and its encoding (not quantised again)."""
        self.frames_since = 0
        self.sends = 0
        self.skipped = 0

    def encoding(self, raw: tuple[float, float, float]) -> tuple[float, float, float] | None:
        if raw != self.raw:  # the same floats: the same encoding
            qk, qb, qf = self.quant
            self.q = (qk(raw[0]), qb(raw[1]), qf(raw[2]))
            self.raw = raw
        return self.q


class DbcLink(LinkCounters):
    """The loader as the project's DBC speaks to it, on one python-can bus.

    Parameters
    ----------
    bus, codec
        The open bus and this node's codec (its E2E channel state).
    plan
        The configuration's rate plan on this codec's contract.
    axes
        The loaded axes.
    max_rx, failure_limit, break_limit, state_timeout_s
        The receive budget per frame, the integrity limits (consecutive E2E failures,
        sequence breaks within :data:`SEQUENCE_WINDOW_S`), the freshness bound.
    now, wall_clock
        The loop's clock, and the clock the bus stamps frames with (None: no stamps;
        age from arrival, sent frames stamped with ``now``).
    sink
        Receives every frame sent and received, for logging or monitoring.
    """

    def __init__(self, bus: Bus, codec: Codec, plan: RatePlan, axes: Sequence[Axis], *,
                 max_rx: int, failure_limit: int, break_limit: int, state_timeout_s: float,
                 now: Callable[[], float], wall_clock: Callable[[], float] | None = None,
                 sink: FrameSink | None = None) -> None:
        self.bus, self.codec, self.plan, self.sink = bus, codec, plan, sink
        self._now, self._wall_clock = now, wall_clock
        self._max_rx, self._timeout = max_rx, state_timeout_s
        self._limit, self._break_limit = failure_limit, break_limit
        self.rx_errors: Counter[str] = Counter()
        self.rx_info: Counter[str] = Counter()
        self._in = Inbox(max_rx, self.rx_errors)
        self._out = Outbox(now, wall_clock, sink)
        self._axes = {ax: AxisReception() for ax in axes}
        self._streams = {codec.frame_id(LoaderState, ax): _StateStream(
            codec.frame_id(LoaderState, ax), rec) for ax, rec in self._axes.items()}
        self._stream_list = tuple(self._streams.values())
        # ids only this node transmits: a frame received on one is a second sender
        self._own_ids: dict[int, Axis | None] = {codec.frame_id(FeelTiming): None,
                                                 codec.frame_id(FeelConfig): None}
        for ax in Axis:
            for kind in _TX_KINDS:
                self._own_ids[codec.frame_id(kind, ax)] = ax
        self._gradient = {ax: _GradientStream((
            codec.quantiser(GradientCommand, "gradient_n_per_m", ax),
            codec.quantiser(GradientCommand, "damping_n_s_per_m", ax),
            codec.quantiser(GradientCommand, "offset_force_n", ax))) for ax in axes}
        self._timing_every = plan.frames(codec.frame_id(FeelTiming))
        self._config_every = plan.frames(codec.frame_id(FeelConfig))
        self._centre_every = {ax: plan.frames(codec.frame_id(CentreCommand, ax)) for ax in axes}
        self._control_every = {ax: plan.frames(codec.frame_id(ControlCommand, ax))
                               for ax in axes}
        self._notes: list[LinkNote] = []

    def gradient_counts(self, axis: Axis) -> tuple[int, int]:
        """GradientCmd frames sent and held back (unchanged, or inside the minimum period)."""
        g = self._gradient[axis]
        return g.sends, g.skipped

    # ------------------------------------------------------------------ send
    def _queue(self, msg: Message) -> None:
        self._out.add(*self.codec.encode(msg, clip=True))

    @staticmethod
    def _feel_config(status: HostStatus, *, stopped: bool = False) -> FeelConfig:
        on = status.axes
        return FeelConfig(frame_period_s=status.period_s, mode=status.mode,
                          pitch=Axis.PITCH in on, roll=Axis.ROLL in on, yaw=Axis.YAW in on,
                          state_period_s=status.state_period_s, stopped=stopped)

    def publish(self, status: HostStatus) -> Sequence[LinkNote]:
        n = status.frame
        if n % self._config_every == 0:  # the frame-rate announcement for monitors
            self._queue(self._feel_config(status))
        if n % self._timing_every == 0:
            st = status.stats
            self._queue(FeelTiming(frame_counter=status.tick_index,
                                   wake_latency_us=st.last_wake_latency_s * 1e6,
                                   compute_us=st.last_compute_s * 1e6,
                                   overruns=st.overruns, missed=st.missed))
        return self.flush()

    def announce_stopped(self, status: HostStatus) -> Sequence[LinkNote]:
        self._queue(self._feel_config(status, stopped=True))
        return self.flush()

    def command(self, frame: int, cmd: AxisCommand) -> bool:
        axis, law = cmd.axis, cmd.law
        kept = True
        if law is not Law.NONE:
            if cmd.mode is CommandMode.LEGACY:
                self._queue(ForceCommand(axis, cmd.f_n))
            else:
                k, centre = cmd.k_n_per_m, cmd.centre_m
                kept = self._send_gradient(cmd, cmd.f_n + k * centre)
                if cmd.blend or frame % self._centre_every[axis] == 0:
                    self._queue(CentreCommand(axis, centre))
        if law is Law.NONE or cmd.mode is CommandMode.LEGACY:
            g = self._gradient[axis]
            g.sent = g.law = None  # the next GradientCmd goes out at once
        if cmd.control is not None:
            # after the law: an ENGAGE or a mode switch finds this frame's command stored
            # (the loader takes over towards it, not towards an older one or none)
            self._queue(ControlCommand(axis, cmd.control, cmd.mode))
        elif law is not Law.NONE and frame % self._control_every[axis] == 0:
            self._queue(ControlCommand(axis, ControlRequest.NONE, cmd.mode))
        return kept

    def _send_gradient(self, cmd: AxisCommand, f_ff: float) -> bool:
        """Queue this frame's GradientCmd if it is due; False if held back with bytes
        that differ (the loader keeps rendering the last one sent).

        Sent when its encoding changes (K, b or F_ff by one LSB or more of the DBC:
        0.05 N/m, 0.02 N s/m, 0.05 N: a smaller change would send the same bytes), but
        at most every ``gradient_min_period_s``; always at least every
        ``gradient_refresh_s``, and at once for the first command, a change of law
        (feel/safe) and a blend.
        """
        g = self._gradient[cmd.axis]
        k, b = cmd.k_n_per_m, cmd.b_n_s_per_m
        q = g.encoding((k, b, f_ff))
        g.frames_since += 1
        changed = q != g.sent
        plan = self.plan
        if (g.sent is None or cmd.blend or cmd.law is not g.law
                or g.frames_since >= plan.gradient_refresh_frames
                or (changed and g.frames_since >= plan.gradient_min_frames)):
            self._queue(GradientCommand(cmd.axis, k, b, f_ff))
            g.sent, g.law = q, cmd.law
            g.frames_since = 0
            g.sends += 1
            return True
        g.skipped += 1
        return not changed  # unchanged bytes: the loader renders exactly this law already

    def flush(self) -> Sequence[LinkNote]:
        return self._out.flush(self.bus)

    # ------------------------------------------------------------------ receive
    def receive(self, now_s: float) -> Sequence[LinkNote]:
        notes = self._notes
        notes.clear()
        streams = self._stream_list
        for stream in streams:
            stream.rec.begin()
            stream.newest, stream.seen = None, False
        wall = self._wall_clock() if self._wall_clock is not None else None
        self._in.drain(self.bus, lambda frame: self._frame(frame, now_s, wall), notes)
        for stream in streams:
            self._settle(stream, now_s, wall)
        return notes

    def _frame(self, frame: Any, now: float, wall: float | None) -> None:
        """Classify one received frame and keep what it says."""
        if frame.is_error_frame:
            self.rx_errors["error_frame"] += 1
            return
        if frame.is_remote_frame:  # the DBC has none: counted, logged as the request it is
            self.rx_errors["remote_frame"] += 1
            if self.sink is not None:
                self.sink(frame.arbitration_id, b"",
                          frame.timestamp if wall is not None else now, True,
                          remote_dlc=frame.dlc)
            return
        arb_id, data, ext = frame.arbitration_id, bytes(frame.data), frame.is_extended_id
        stream = None if ext else self._streams.get(arb_id)
        if stream is not None:  # every frame on a state id counts for its rate
            stamped = wall is not None and frame.timestamp > 0.0
            stream.rec.frame_times_s.append(frame.timestamp if stamped else now)
        if self.sink is not None:
            # real buses stamp frames on arrival (python-can timestamps, wall clock)
            self.sink(arb_id, data, frame.timestamp if wall is not None else now, True)
        if not ext and arb_id in self._own_ids:
            self._second_sender(arb_id)
            return
        rec = self.codec.receive(arb_id, data, is_extended_id=ext)
        if stream is not None and rec.status is not None:
            stream.seen = True  # the P01 receiver checked a frame on this id
        if rec.kind is not None:
            self._rejected(stream, rec.kind, now)
            return
        if stream is None:
            return
        if not rec.usable:
            self.rx_info["syncing"] += 1  # valid, but the sequence is not yet trusted
            return
        stream.rec.consecutive_errors = 0
        if stream.newest is not None:
            stream.rec.superseded_count += 1  # newest state wins
            self.rx_info["superseded"] += 1
        assert isinstance(rec.message, LoaderState)
        stream.newest = (rec.message, frame.timestamp)

    def _second_sender(self, arb_id: int) -> None:
        self.rx_errors["foreign"] += 1
        owner = self._own_ids[arb_id]
        if owner is None:
            self._notes.append(LinkNote(LoopEventKind.FOREIGN_TIMING, f"0x{arb_id:x}"))
        elif owner in self._axes:
            rec = self._axes[owner]
            rec.foreign = True
            rec.foreign_count += 1

    def _rejected(self, stream: _StateStream | None, kind: str, now: float) -> None:
        self.rx_errors[kind] += 1
        if stream is None:
            return
        rec = stream.rec
        if kind == "conflict":
            rec.foreign = True  # same counter, other content: a second sender
            rec.foreign_count += 1
        elif kind in E2E_FAILURE_KINDS:
            rec.consecutive_errors += 1
            if kind == "sequence":
                rec.breaks.append(now)
                if len(rec.breaks) > self._break_limit:
                    rec.breaks.popleft()

    def _settle(self, stream: _StateStream, now: float, wall: float | None) -> None:
        """The newest state of an axis, unless too old to use; the integrity verdict; the
        P01 receive cycle (:meth:`_no_new_data`)."""
        rec = stream.rec
        if stream.newest is not None:
            msg, stamp = stream.newest
            age = max(0.0, wall - stamp) if wall is not None and stamp > 0.0 else 0.0
            if age > self._timeout:
                rec.stale_count += 1  # even the newest state of this frame is too old
                self.rx_errors["stale"] += 1
            else:
                rec.state, rec.state_time_s = msg, now - age
        # a replayed block or a second sender passes P01 in runs between breaks of
        # the sequence: sequence_break_limit breaks within SEQUENCE_WINDOW_S are a fault
        br, errors = rec.breaks, rec.consecutive_errors
        breaks = len(br) >= self._break_limit and now - br[0] <= SEQUENCE_WINDOW_S
        rec.integrity_ok = errors < self._limit and not breaks
        rec.integrity_failures = len(br) if breaks else errors
        self._no_new_data(stream)

    def _no_new_data(self, stream: _StateStream) -> None:
        """A receive cycle of a state id is its state period: NONEWDATA only when a
        whole state period (``state_frames`` frames) passed without a frame on it."""
        if stream.seen:
            stream.missing = 0
        else:
            stream.missing += 1
            if stream.missing >= self.plan.state_frames:
                stream.missing = 0
                self.codec.no_new_data(stream.arb_id)


__all__ = ["RX_ERROR_KINDS", "RX_UNUSED_KINDS", "SEQUENCE_WINDOW_S", "DbcLink", "FrameSink"]
