"""The simulated world: the virtual loader in lockstep with the feel computer.

Both sides run in one thread on one :class:`SimulatedClock`. Between two
feel-computer frames the world runs every loader sample strictly before the
next deadline (``advance_before``); at the deadline itself the feel computer
publishes first and then the world runs the loader sample at that instant
(``advance_to``), so the loader applies a command sent at ``nT`` from ``nT``
and the feel computer reads the state sampled at ``nT`` -- the paper's
synchronous hybrid. Sample instants are integer multiples of the loader
period, so nothing drifts.

A tap bus on the same channel sees every frame; the world stamps each with
the simulated time it was sent, for the log. The loader-rate traces come from
the plant itself at every loader sample (the loader sends ``LoaderState`` only
every ``loader.state_period_s``), quantised exactly as the codec quantises a
state frame (:meth:`loader_rt.codec.Contract.quantiser`): the same numbers a
decode of a state frame of every sample would give.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable, Sequence
from typing import Protocol

from loader_rt.bus import Bus
from loader_rt.codec import Codec
from loader_rt.messages import Axis, LoaderState
from loader_rt.plant.dynamics import PilotForce, flat_span
from loader_rt.plant.node import VirtualLoader
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.wire import FrameSink

_EPS_S = 1e-9

Quantiser = Callable[[float], float]


class EmulatedDrive(Protocol):
    """What the world drives of an emulated drive behind a real protocol (the ODrive's,
    the moteus's, CiA 402): the sample contract of :class:`VirtualLoader`, its own frame ids and
    its own resolution (:class:`~loader_rt.plant.odrive_node.EmulatedOdrive`,
    :class:`~loader_rt.plant.moteus_node.EmulatedMoteus`)."""

    period_s: float
    observer: Callable[[Axis, float, float, float], None] | None
    samples: int

    @property
    def rx_ids(self) -> frozenset[int]: ...

    def trace_quantisers(self) -> dict[Axis, tuple[Quantiser, Quantiser]]: ...

    def sample(self, now_s: float) -> None: ...

    def run_samples(self, times_s: Sequence[float], *,
                    before_send: Callable[[float], None] | None = None,
                    after_send: Callable[[float], None] | None = None) -> None: ...



class LoaderTrace:
    """Loader-rate samples of one axis, as its state frames would carry them.

    Compact and bounded: three ``array('d')`` (8 bytes a sample, no per-sample
    objects), at most ``limit`` samples. The arrays support ``len``, indexing,
    slicing and iteration, and ``np.asarray`` views them without a copy.
    """

    __slots__ = ("force_n", "limit", "position_m", "time_s")

    def __init__(self, limit: int = 2_000_000) -> None:
        self.limit = limit
        self.time_s = array("d")
        self.position_m = array("d")
        self.force_n = array("d")

    def add(self, t_s: float, position_m: float, force_n: float) -> None:
        """Append one sample (dropped once ``limit`` samples are held)."""
        if len(self.time_s) < self.limit:
            self.time_s.append(t_s)
            self.position_m.append(position_m)
            self.force_n.append(force_n)


class Shifted:
    """A pilot input delayed by ``delay_s`` (so a step lands after engagement)."""

    __slots__ = ("delay_s", "pilot")

    def __init__(self, pilot: PilotForce, delay_s: float) -> None:
        self.pilot, self.delay_s = pilot, delay_s

    def force_n(self, t_s: float) -> float:
        return self.pilot.force_n(t_s - self.delay_s)

    def left_force_n(self, t_s: float) -> float:
        return self.pilot.left_force_n(t_s - self.delay_s)

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        d = self.delay_s
        return tuple(b + d for b in self.pilot.breaks(t0_s - d, t1_s - d))

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        return self.pilot.constant_between(t0_s - self.delay_s, t1_s - self.delay_s)

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        # the inner input is asked at t - delay_s: the end moves by the delay, less a
        # margin far above the rounding of that subtraction, so that t < end implies
        # t - delay_s < the inner end (flat_span's promise holds exactly)
        d = self.delay_s
        span = flat_span(self.pilot, t0_s - d)
        if span is None:
            return None
        value, end = span
        if end == math.inf:
            return value, end
        return value, end + d - 1e-9 * (1.0 + abs(end) + abs(d))


class SimWorld:
    """Drives a :class:`VirtualLoader` (or an emulated drive, :class:`EmulatedDrive`:
    its frames and float32 resolution) on a simulated clock.

    With a ``tap``, every loader sample of every axis is traced (``traces``),
    quantised at the DBC's ``LoaderState`` resolution, whether or not the loader
    sent a state frame at that sample.

    ``batch`` (default): the loader samples between two deadlines run as one
    :meth:`VirtualLoader.run_samples` call where that gives the same results
    (see :meth:`_batchable`); ``False``: one ``sample`` call each (the reference).
    """

    def __init__(
        self,
        loader: VirtualLoader | EmulatedDrive,
        clock: SimulatedClock,
        *,
        tap: Bus | None = None,
        sink: FrameSink | None = None,
        codec: Codec | None = None,
        trace_limit: int = 2_000_000,
        batch: bool = True,
    ) -> None:
        self.loader = loader
        self.batch = batch
        self.clock = clock
        self.tap = tap
        self.sink = sink
        self.codec = codec or Codec()
        self.period_s = loader.period_s
        self.traces: dict[Axis, LoaderTrace] = {}
        self._trace_limit = trace_limit
        self._k = 0
        # an emulated drive: its own frames, its own (float32) resolution
        self._loader_ids = loader.rx_ids if not isinstance(loader, VirtualLoader) else \
            frozenset(self.codec.frame_id(LoaderState, axis) for axis in Axis)
        if tap is not None:
            quant = loader.trace_quantisers() if not isinstance(loader, VirtualLoader) else {
                axis: (self.codec.quantiser(LoaderState, "position_m", axis),
                       self.codec.quantiser(LoaderState, "force_n", axis))
                for axis in loader.axes}
            traces = self.traces
            # per axis: (time, position, force) appends and the quantisers, bound once
            sinks: dict[Axis, tuple[Callable[[float], None], Callable[[float], None],
                                    Callable[[float], None], array[float],
                                    Callable[[float], float], Callable[[float], float]]] = {}

            def observe(axis: Axis, t_s: float, position_m: float, force_n: float) -> None:
                got = sinks.get(axis)
                if got is None:
                    tr = traces[axis] = LoaderTrace(trace_limit)
                    got = sinks[axis] = (tr.time_s.append, tr.position_m.append,
                                         tr.force_n.append, tr.time_s, *quant[axis])
                add_t, add_x, add_f, times, qx, qf = got
                x_q, f_q = qx(position_m), qf(force_n)  # (LoaderTrace.add, inline)
                if len(times) < trace_limit:
                    add_t(t_s)
                    add_x(x_q)
                    add_f(f_q)

            loader.observer = observe
        self._observe = loader.observer if tap is not None else None
        ready = getattr(tap, "rx_ready", None)
        self._tap_ready: Callable[[], bool] | None = ready if callable(ready) else None
        discard = getattr(tap, "discard_rx", None)
        self._tap_discard: Callable[[], int] | None = discard if callable(discard) else None

    def _run_until(self, t_s: float, *, inclusive: bool) -> None:
        limit = t_s + _EPS_S if inclusive else t_s - _EPS_S
        period, clock, sample, drain = self.period_s, self.clock, self.loader.sample, self.drain_tap
        k = self._k
        if k * period > limit:
            return  # no sample before the deadline (the loader runs at the frame rate)
        if (k + 1) * period <= limit and self._batchable():
            times: list[float] = []
            while (t := k * period) <= limit:
                times.append(t)
                k += 1
            if self._tap_ready is not None and self._tap_ready():
                # frames already on the tap are stamped with the first sample (as below)
                clock.set(max(times[0], clock.now()))
                sample(times[0])
                self._k += 1
                drain(times[0])
                times = times[1:]
            if times:
                self.loader.run_samples(times, before_send=self._set_clock,
                                        after_send=self._drain_at if self.tap is not None
                                        else None)
                clock.set(max(times[-1], clock.now()))
            self._k = k
            return
        while (t := k * period) <= limit:
            clock.set(max(t, clock.now()))
            sample(t)
            k += 1
            self._k = k
            drain(t)

    def _batchable(self) -> bool:
        """True if the loader's samples may run as a batch (:meth:`VirtualLoader.run_samples`)
        with the same results as one :meth:`~VirtualLoader.sample` call each, the clock
        set before each and the tap drained after each.

        In the lockstep nothing but the loader sends while it samples, so the tap holds
        frames only after a sample that sent some (or at the start, checked); the clock
        is read only by a bus that stamps from it (set before the loader's sends) and by
        the sink (set before each drain); the loader's own hooks (``halt``,
        ``after_sample``) are given ``now_s``. Not batched: an observer other than the
        world's own, or a tap that cannot say whether it holds frames.
        """
        loader = self.loader
        return (self.batch
                and (loader.observer is None or loader.observer is self._observe)
                and (self.tap is None or self._tap_ready is not None))

    def _set_clock(self, t_s: float) -> None:
        clock = self.clock
        clock.set(max(t_s, clock.now()))

    def _drain_at(self, t_s: float) -> None:
        clock = self.clock
        clock.set(max(t_s, clock.now()))
        self.drain_tap(t_s)

    def advance_before(self, t_s: float) -> None:
        """Run every loader sample strictly before ``t_s``."""
        self._run_until(t_s, inclusive=False)

    def advance_to(self, t_s: float) -> None:
        """Stamp what the feel computer just sent, then run the loader sample at ``t_s``."""
        self.drain_tap(t_s)
        self._run_until(t_s, inclusive=True)

    def drain_tap(self, t_s: float) -> None:
        """Read every frame the tap saw, stamp it ``t_s`` and log it, as the feel computer
        sees the bus: the loader's frames (``LoaderState``) received, its own sent."""
        tap = self.tap
        if tap is None:
            return
        if self.sink is None and self._tap_discard is not None:
            self._tap_discard()  # nobody logs them: receiving them all is dropping them
            return
        recv, sink, rx_ids = tap.recv, self.sink, self._loader_ids
        while (frame := recv(timeout=0.0)) is not None:
            if sink is not None:
                arb_id = frame.arbitration_id
                if frame.is_fd:
                    sink(arb_id, bytes(frame.data), t_s, arb_id in rx_ids, fd=True,
                         extended=frame.is_extended_id)
                elif frame.is_remote_frame:
                    sink(arb_id, bytes(frame.data), t_s, arb_id in rx_ids, remote_dlc=frame.dlc)
                else:  # (a plain four-argument sink sees every data frame)
                    sink(arb_id, bytes(frame.data), t_s, arb_id in rx_ids)
