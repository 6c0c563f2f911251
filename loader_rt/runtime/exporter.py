"""Prometheus collectors over the live objects of the daemon (``run``) and the plant.

Nothing here runs on the frame path: :class:`DaemonCollector` and
:class:`PlantCollector` read the objects the frame loop updates only when a
scrape calls ``collect()`` (see :mod:`loader_rt.runtime.metrics` for where).

Reading the live objects
------------------------
``run`` and ``plant`` render scrapes in the frame loop's own thread, between
frames: every read sees the objects as a frame left them. The collectors are also
safe behind a server thread (:func:`~loader_rt.runtime.metrics.serve_metrics`),
where the frame path mutates them concurrently under the GIL; what one read can
see half-done there:

- ints and floats (``frames``, ``overruns``, ``last_rendered_n`` ...) are read in
  one bytecode: always a value the frame path wrote;
- the per-axis supervision state and the loader state are immutable objects the
  frame path *replaces* (``rt.sup, decision = supervise(...)``): taken once
  (``sup = rt.sup``), their fields are consistent with each other;
- the ``Counter`` objects (``rx_errors`` by kind) gain keys on the frame path, so
  they are never iterated in place: ``dict(counter)`` copies them in one C call
  (``PyDict_Merge``'s fast path: ``Counter`` does not override ``__iter__``), which
  no other thread can interleave with;
- the HDR histograms' count arrays are copied once (numpy, up to the highest
  recorded index) and the buckets, count and sum all derive from that copy, so
  ``_count`` always equals the ``+Inf`` bucket;
- ``loop.axes`` is built once at construction and never changes size.

Figures of different families may come from different frames (a scrape spans a
few frames); each family is consistent in itself.

Labels
------
Every series names its exporter with :data:`LABEL` (``loader``: the ``--config``
file's name, i.e. the systemd instance, or ``--metrics-name``), never ``instance`` or
``job``: those belong to the scraper, which sets them from the target, so ``up``
joins every series and a daemon that is down shows as ``up == 0`` beside its own
series. Every counter family has a series from the first scrape, at zero, for each
of its known label values (rejected frames by kind ...), so a rate is never "No data".
Bus time is counted in bytes on the wire (bits / 8: Prometheus' base unit).

Histograms
----------
The frame wake latency and compute time are Prometheus histograms (type
``histogram``: cumulative ``le`` buckets, ``_count``, ``_sum``; prometheus-client
exposes the classic form, which every Prometheus and Grafana reads) with
:data:`BUCKETS_S`, 1-1.5-2-3-5-7.5 per decade from 10 us to 10 ms, derived at scrape
time from the scheduler's HDR histograms (3 significant figures: a bucket edge is
resolved to 0.1 %, so a value within 0.1 % above an edge may be counted in it).
The frame path keeps recording only what it already records.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    InfoMetricFamily,
    StateSetMetricFamily,
)
from prometheus_client.registry import Collector
from prometheus_client.utils import floatToGoString

from loader_rt.codec import REJECT_KINDS, frame_bits
from loader_rt.config import Profile
from loader_rt.feel.supervision import Phase
from loader_rt.flight.link_metrics import link_families
from loader_rt.messages import LoaderState
from loader_rt.plant.node import RX_ERROR_KINDS as NODE_RX_ERROR_KINDS
from loader_rt.runtime.dbc_link import RX_ERROR_KINDS as LOOP_RX_ERROR_KINDS
from loader_rt.runtime.dbc_link import RX_UNUSED_KINDS
from loader_rt.runtime.metrics import (
    LABEL,
    BusTally,
    FramePace,
    LoopMetricsServer,
    MetricsAddress,
    serve_metrics_loop,
)
from loader_rt.runtime.timing import FrameStats, LatencyHistogram

if TYPE_CHECKING:
    from prometheus_client.metrics_core import Metric

    from loader_rt.bus import LogWriter
    from loader_rt.flight.model import FlightModel
    from loader_rt.plant.node import VirtualLoader
    from loader_rt.runtime.loop import FeelLoop

BUCKETS_S: tuple[float, ...] = (
    10e-6, 15e-6, 20e-6, 30e-6, 50e-6, 75e-6,
    100e-6, 150e-6, 200e-6, 300e-6, 500e-6, 750e-6,
    1e-3, 1.5e-3, 2e-3, 3e-3, 5e-3, 7.5e-3, 10e-3)
"""Histogram bucket upper bounds (seconds), 10 us to 10 ms."""

_LE = tuple(floatToGoString(le) for le in BUCKETS_S)  # type: ignore[no-untyped-call]
"""The ``le`` label values, formatted as prometheus-client formats its own."""

RUN_RX_ERROR_KINDS = (*REJECT_KINDS, *LOOP_RX_ERROR_KINDS)
"""Every kind of ``loader_rt_rx_errors_total``: the codec's and the frame loop's."""

PLANT_RX_ERROR_KINDS = (*REJECT_KINDS, *NODE_RX_ERROR_KINDS)
"""Every kind of ``loader_rt_plant_rx_errors_total``."""

PHASES = tuple(p.value for p in Phase)
"""The phase state set: one series per value of :class:`~loader_rt.feel.supervision.Phase`."""

# ------------------------------------------------------------------ histograms


class _Layout:
    """Per HDR layout: the count index of each bucket edge and each index's value (s)."""

    __slots__ = ("dtype", "edge_index", "value_s")

    def __init__(self, h: Any) -> None:
        self.dtype = np.dtype(f"u{ctypes.sizeof(h.counts._type_)}")
        self.edge_index = np.array([h.get_counts_array_index(round(le * 1e9))
                                    for le in BUCKETS_S])
        # the median equivalent value of each index, as HDR's own mean takes it; once per
        # process (~30k indices, ~20 ms), at start-up, never during a scrape
        lo = [h.get_value_from_index(i) for i in range(h.counts_len)]
        mid = [v + ((h.get_highest_equivalent_value(v) - v + 1) >> 1) for v in lo]
        self.value_s = np.asarray(mid, dtype=float) * 1e-9


_layouts: dict[tuple[int, int, int], _Layout] = {}


def _layout(h: Any) -> _Layout:
    key = (h.counts_len, h.unit_magnitude, h.sub_bucket_half_count_magnitude)
    layout = _layouts.get(key)
    if layout is None:
        layout = _layouts[key] = _Layout(h)
    return layout


def prepare(hist: LatencyHistogram) -> None:
    """Compute the bucket layout of ``hist``'s kind now (before the frames start)."""
    _layout(hist._h)


def histogram_buckets(hist: LatencyHistogram) -> tuple[list[tuple[str, float]], float]:
    """Cumulative ``(le, count)`` buckets (with ``+Inf``) and the sum in seconds.

    Works on the few hundred occupied indices of the ~30k-entry count array, and on
    no BLAS routine: a BLAS
    dot product of the whole array was measured to cost milliseconds on a loaded
    machine (OpenBLAS wakes, then spins, its worker threads beside the frame loop).
    Everything derives from one copy of the count array (see the module docstring).
    """
    h = hist._h  # the HDR histogram of LatencyHistogram (its counts are the data)
    layout = _layout(h)
    # one copy of the whole buffer first (numpy may release the GIL in nonzero(), and
    # the frame thread of a threaded server must not change what it counts)
    top = h.get_counts_array_index(h.max_value) + 1 if h.max_value else 0  # nothing above
    snapshot = np.frombuffer(h.counts, dtype=layout.dtype)[:top].copy()
    occupied = np.flatnonzero(snapshot)
    counts = snapshot[occupied].astype(np.float64)
    cum = np.cumsum(counts)
    total = float(cum[-1]) if cum.size else 0.0
    upto = np.searchsorted(occupied, layout.edge_index, side="right")  # indices <= each edge
    buckets = [(le, float(cum[n - 1]) if n else 0.0) for le, n in zip(_LE, upto, strict=True)]
    buckets.append(("+Inf", total))
    return buckets, float(np.multiply(counts, layout.value_s[occupied]).sum())


def latency_family(name: str, doc: str, labels: Sequence[str],
                   rows: Sequence[tuple[Sequence[str], LatencyHistogram]]) -> HistogramMetricFamily:
    """One histogram family, a series per ``(label values, histogram)`` row."""
    fam = HistogramMetricFamily(name, doc, labels=list(labels), unit="seconds")
    for values, hist in rows:
        buckets, total_s = histogram_buckets(hist)
        fam.add_metric(list(values), buckets, total_s)
    return fam


def by_kind(name: str, counts: dict[str, int], known: Sequence[str]
            ) -> list[tuple[Sequence[str], float]]:
    """Rows ``([name, kind], count)`` for every known kind (0 if not seen yet) and any
    other kind seen, in a stable order."""
    merged = {**dict.fromkeys(known, 0), **counts}
    return [([name, k], float(v)) for k, v in sorted(merged.items())]


def counter(name: str, doc: str, labels: Sequence[str],
            rows: Sequence[tuple[Sequence[str], float]]) -> CounterMetricFamily:
    fam = CounterMetricFamily(name, doc, labels=list(labels))
    for values, v in rows:
        fam.add_metric(list(values), v)
    return fam


def gauge(name: str, doc: str, labels: Sequence[str],
          rows: Sequence[tuple[Sequence[str], float]], unit: str = "") -> GaugeMetricFamily:
    fam = GaugeMetricFamily(name, doc, labels=list(labels), unit=unit)
    for values, v in rows:
        fam.add_metric(list(values), v)
    return fam


def frame_families(prefix: str, name: str, stats: FrameStats) -> Iterator[Metric]:
    """The scheduler's counters and histograms (``run``, ``plant``, and the monitor's own)."""
    lab, row = [LABEL], [name]
    yield counter(f"{prefix}_frames", "Frames run on the fixed-period grid.", lab,
                  [(row, stats.frames)])
    yield counter(f"{prefix}_frame_overruns", "Frames whose work ran past the next deadline.",
                  lab, [(row, stats.overruns)])
    yield counter(f"{prefix}_frames_missed", "Grid frames that never ran (woke too late).",
                  lab, [(row, stats.missed)])
    yield latency_family(f"{prefix}_frame_wake_latency",
                         "Frame start minus its deadline (scheduler).", lab,
                         [(row, stats.wake_latency)])
    yield latency_family(f"{prefix}_frame_compute", "Time spent in the frame's work.", lab,
                         [(row, stats.compute)])
    yield gauge(f"{prefix}_frame_last_wake_latency", "Wake latency of the latest frame.", lab,
                [(row, stats.last_wake_latency_s)], unit="seconds")
    yield gauge(f"{prefix}_frame_last_compute", "Compute time of the latest frame.", lab,
                [(row, stats.last_compute_s)], unit="seconds")


def wire_bytes(counts: Sequence[int], *, worst_case: bool = False) -> float:
    """Bus time of classic frames counted by DLC (``counts[dlc]``), in bytes on the wire
    (:func:`loader_rt.codec.frame_bits` / 8: a fraction of a byte is kept)."""
    return sum(n * frame_bits(dlc, worst_case=worst_case)
               for dlc, n in enumerate(counts[:9])) / 8.0


def bus_families(prefix: str, name: str, tally: BusTally,
                 bitrate_bps: float) -> Iterator[Metric]:
    """Frames and their bus time sent and received (``rate()`` of the bytes over the
    capacity is the bus load)."""
    lab = [LABEL, "direction"]
    frames: list[tuple[Sequence[str], float]] = []
    wire: list[tuple[Sequence[str], float]] = []
    worst: list[tuple[Sequence[str], float]] = []
    for direction, counts in (("rx", list(tally.rx)), ("tx", list(tally.tx))):
        row = [name, direction]
        frames.append((row, sum(counts)))
        wire.append((row, wire_bytes(counts)))
        worst.append((row, wire_bytes(counts, worst_case=True)))
    yield counter(f"{prefix}_bus_frames", "CAN frames this process sent (tx) and received (rx).",
                  lab, frames)
    yield counter(f"{prefix}_bus_wire_bytes", "Bus time of those frames in bytes on the wire, "
                  "without stuff bits (loader_rt.codec.frame_bits / 8: 47 + 8 DLC bits per "
                  "classic frame).", lab, wire)
    yield counter(f"{prefix}_bus_wire_bytes_worst_case", "Bus time of those frames in bytes "
                  "with the worst-case stuff bits.", lab, worst)
    yield capacity_family(prefix, name, bitrate_bps)


def capacity_family(prefix: str, name: str, bitrate_bps: float) -> Metric:
    """The bus's nominal bit rate in bytes per second (load = rate(wire bytes) / this)."""
    return gauge(f"{prefix}_bus_capacity", "Nominal bit rate of the bus / 8 (bus load = "
                 "rate(..._bus_wire_bytes_total) / this).", [LABEL],
                 [([name], bitrate_bps / 8.0)], unit="bytes_per_second")


def _phase_family(name: str, rows: Sequence[tuple[Sequence[str], str]]) -> StateSetMetricFamily:
    fam = StateSetMetricFamily(name, "Supervision phase of the axis (one series per phase, "
                               "1 for the current one).", labels=[LABEL, "axis"])
    for values, phase in rows:
        fam.add_metric(list(values), {p: p == phase for p in PHASES})
    return fam


# ------------------------------------------------------------------ the daemon


class DaemonCollector(Collector):
    """The metrics of ``loader-rt run`` (see the module docstring for the reads).

    Parameters
    ----------
    name
        The :data:`LABEL` value (the configuration's name or ``--metrics-name``).
    loop, stats, log
        Return the live :class:`~loader_rt.runtime.loop.FeelLoop`, the scheduler's
        :class:`FrameStats` and the log writer (each None until it exists).
    tally
        The frame-path :class:`BusTally` of the frames sent and received.
    bitrate_bps
        The bus's nominal bit rate.
    load_limit
        The configured bus budget (``bus.load_limit``, worst-case load, 0..1).
    info
        Constant labels of the ``loader_rt_run_info`` metric (profile, clock ...).
    flight
        Returns the flight model (None: none, or not open yet): its link's families
        (``loader_rt.flight.link_metrics``).
    """

    def __init__(self, name: str, *, loop: Callable[[], FeelLoop | None],
                 stats: Callable[[], FrameStats | None], log: Callable[[], LogWriter | None],
                 tally: BusTally, bitrate_bps: float, load_limit: float = 0.8,
                 info: dict[str, str] | None = None,
                 flight: Callable[[], FlightModel | None] | None = None) -> None:
        self.name = name
        self._loop, self._stats, self._log = loop, stats, log
        self._flight = flight
        self.tally = tally
        self.bitrate_bps = float(bitrate_bps)
        self.load_limit = float(load_limit)
        self.info = dict(info or {})
        self._idle = FrameStats()  # the zeros served before the frames start
        prepare(LatencyHistogram())

    def collect(self) -> Iterator[Metric]:
        name = self.name
        loop, stats = self._loop(), self._stats()
        info = dict(self.info)
        if loop is not None:
            info["mode"] = loop.feel_mode
        fam = InfoMetricFamily("loader_rt_run", "The daemon's configuration.", labels=[LABEL])
        fam.add_metric([name], info)
        yield fam
        yield from frame_families("loader_rt", name, stats if stats is not None else self._idle)
        yield from self._loop_families(name, loop)
        yield from bus_families("loader_rt", name, self.tally, self.bitrate_bps)
        yield gauge("loader_rt_bus_load_limit", "The bus budget: worst-case load refused above "
                    "this at start-up (bus.load_limit; the bus-load alert's threshold).",
                    [LABEL], [([name], self.load_limit)], unit="ratio")
        yield from self._log_families(name, self._log())
        yield from link_families(name, self._flight() if self._flight is not None else None,
                                 label=LABEL)

    def _loop_families(self, name: str, loop: FeelLoop | None) -> Iterator[Metric]:
        lab = [LABEL]
        errors: dict[str, int] = {}
        unused: dict[str, int] = {}
        if loop is not None:
            errors, unused = dict(loop.rx_errors), dict(loop.rx_info)  # one C call each
        yield counter("loader_rt_rx_errors", "Rejected received frames by kind (E2E crc/"
                      "sequence/..., foreign, stale, flood_deferred, error_frame ...).",
                      [LABEL, "kind"], by_kind(name, errors, RUN_RX_ERROR_KINDS))
        yield counter("loader_rt_rx_unused", "Valid frames not used, by kind (syncing, "
                      "superseded).", [LABEL, "kind"], by_kind(name, unused, RX_UNUSED_KINDS))
        yield counter("loader_rt_tx_failures", "Frames the bus refused to send.", lab,
                      [([name], getattr(loop, "tx_failures", 0))])
        yield counter("loader_rt_events_dropped", "Events dropped from the bounded event log.",
                      lab, [([name], loop.events.dropped if loop is not None else 0)])
        if loop is None:
            return
        axes = list(loop.axes.values())  # built once, never resized
        ax_lab = [LABEL, "axis"]
        phases, attempts, gain, force, position = [], [], [], [], []
        foreign, stale, superseded = [], [], []
        for rt in axes:
            row = [name, rt.axis.label]
            sup, state = rt.sup, rt.state  # immutable, replaced whole by the frame path
            phases.append((row, sup.phase.value))
            attempts.append((row, float(sup.attempts)))
            gain.append((row, sup.gain))
            force.append((row, rt.last_rendered_n))
            position.append((row, state.position_m if isinstance(state, LoaderState)
                             else math.nan))
            foreign.append((row, rt.foreign))
            stale.append((row, rt.stale))
            superseded.append((row, rt.superseded))
        yield _phase_family("loader_rt_axis_phase", phases)
        yield gauge("loader_rt_axis_recovery_attempts", "Automatic recovery attempts used "
                    "(forgiven after attempts_reset_s RUNNING).", ax_lab, attempts)
        yield gauge("loader_rt_axis_feel_gain", "Fade gain of the law (0..1).", ax_lab, gain)
        yield gauge("loader_rt_axis_rendered_force", "Force the loader renders under the last "
                    "command (K x + b x' + F at the sampled state).", ax_lab, force,
                    unit="newtons")
        yield gauge("loader_rt_axis_position", "Stick position of the newest usable loader "
                    "state (NaN before the first).", ax_lab, position, unit="meters")
        yield counter("loader_rt_axis_foreign_frames", "Frames from a second sender on this "
                      "axis's ids.", ax_lab, foreign)
        yield counter("loader_rt_axis_stale_states", "Loader states dropped as too old.",
                      ax_lab, stale)
        yield counter("loader_rt_axis_superseded_states", "Valid loader states replaced by a "
                      "newer one in the same frame.", ax_lab, superseded)

    @staticmethod
    def _log_families(name: str, writer: LogWriter | None) -> Iterator[Metric]:
        lab = [([name], 1.0 if writer is not None else 0.0)]
        yield gauge("loader_rt_log_enabled", "1 when frames are logged (--log).", [LABEL], lab)
        failed = writer is not None and writer.failed is not None
        yield gauge("loader_rt_log_failed", "1 once the log could not be written (disk "
                    "full, I/O error).", [LABEL], [([name], 1.0 if failed else 0.0)])
        written = writer.frames_written if writer is not None else 0
        yield counter("loader_rt_log_frames_written", "Frames handed to the log writer.",
                      [LABEL], [([name], written)])


# ------------------------------------------------------------------ the plant


class PlantCollector(Collector):
    """The metrics of ``loader-rt plant``: the virtual loader's counters and timing.

    ``loader`` and ``stats`` return the live :class:`~loader_rt.plant.node.VirtualLoader`
    and its scheduler's :class:`FrameStats` (None until they exist: the server starts
    before the bus is opened: the counters are then at zero); ``send_failures`` the
    bus's dropped sends (``ContainedBus.send_failures``).
    """

    def __init__(self, name: str, *, loader: Callable[[], VirtualLoader | None],
                 stats: Callable[[], FrameStats | None],
                 send_failures: Callable[[], int] = lambda: 0,
                 bitrate_bps: float = 0.0) -> None:
        self.name = name
        self._loader, self._stats = loader, stats
        self._send_failures = send_failures
        self.bitrate_bps = float(bitrate_bps)
        self._idle = FrameStats()  # the zeros served before the frames start
        prepare(LatencyHistogram())

    def collect(self) -> Iterator[Metric]:
        name, ld, stats = self.name, self._loader(), self._stats()
        lab, row = [LABEL], [name]
        # the loader's counters read together, before the first family is handed out (a
        # render spans frames): samples and frames sent agree with each other
        samples = rx_commands = rx_frames = tx_frames = foreign = 0
        errors: dict[str, int] = {}
        tx_bytes = 0.0
        if ld is not None:
            dlc = next(m.length for m in ld.codec.messages() if m.message_type is LoaderState)
            samples, rx_commands, foreign = ld.samples, ld.rx_commands, ld.foreign_frames
            rx_frames, tx_frames = ld.rx_frames, ld.tx_frames
            tx_bytes = tx_frames * frame_bits(dlc) / 8.0
            errors = dict(ld.rx_errors)  # one C call (see the module docstring)
        yield capacity_family("loader_rt_plant", name, self.bitrate_bps)
        yield from frame_families("loader_rt_plant", name,
                                  stats if stats is not None else self._idle)
        yield counter("loader_rt_plant_samples", "Loader samples run.", lab, [(row, samples)])
        yield counter("loader_rt_plant_rx_commands", "Command frames accepted.", lab,
                      [(row, rx_commands)])
        yield counter("loader_rt_plant_bus_frames", "CAN frames sent (tx: LoaderState) and "
                      "received (rx: data frames).", [LABEL, "direction"],
                      [([name, "rx"], rx_frames), ([name, "tx"], tx_frames)])
        yield counter("loader_rt_plant_bus_wire_bytes", "Bus time of the LoaderState frames "
                      "sent, in bytes on the wire (no stuff bits; frame_bits / 8).",
                      [LABEL, "direction"], [([name, "tx"], tx_bytes)])
        yield counter("loader_rt_plant_foreign_frames", "Frames from a second sender.", lab,
                      [(row, foreign)])
        yield counter("loader_rt_plant_tx_failures", "Frames the bus refused to send.", lab,
                      [(row, self._send_failures())])
        yield counter("loader_rt_plant_rx_errors", "Rejected frames by kind.",
                      [LABEL, "kind"], by_kind(name, errors, PLANT_RX_ERROR_KINDS))
        if ld is None:
            return
        ax_lab = [LABEL, "axis"]
        engaged, latched, fault, force, position = [], [], [], [], []
        for axis in ld.axes:
            r = ld.axis_state(axis)
            arow = [name, axis.label]
            engaged.append((arow, float(r.engaged)))
            latched.append((arow, float(r.watchdog_latched)))
            fault.append((arow, float(r.fault)))
            force.append((arow, r.force_n))
            position.append((arow, r.position_m))
        yield gauge("loader_rt_plant_axis_engaged", "1 while the axis is engaged.", ax_lab,
                    engaged)
        yield gauge("loader_rt_plant_axis_latched", "1 while the axis's fault is latched.",
                    ax_lab, latched)
        yield gauge("loader_rt_plant_axis_fault", "1 while the axis reports a fault.", ax_lab,
                    fault)
        yield gauge("loader_rt_plant_axis_force", "Loader force applied (law + end stop).",
                    ax_lab, force, unit="newtons")
        yield gauge("loader_rt_plant_axis_position", "Stick position (unquantised).", ax_lab,
                    position, unit="meters")


async def serve_daemon_metrics(address: MetricsAddress, *, name: str, profile: Profile,
                               simulated: bool, loop: Callable[[], FeelLoop | None],
                               stats: Callable[[], FrameStats | None],
                               log: Callable[[], LogWriter | None], tally: BusTally,
                               flight: Callable[[], FlightModel | None],
                               cache_s: float) -> LoopMetricsServer:
    """Serve a run's metrics at ``address`` for the whole run (the daemon's families,
    rendered right after frames on a real clock: :class:`FramePace`)."""
    collector = DaemonCollector(
        name, loop=loop, stats=stats, log=log, tally=tally, flight=flight,
        bitrate_bps=profile.bus.bitrate, load_limit=profile.bus.load_limit,
        info={"profile": profile.name, "clock": "simulated" if simulated else "real"})
    pace = None if simulated else FramePace(stats, profile.period_s)
    return await serve_metrics_loop(address, [collector], pace=pace, name=name,
                                    cache_s=cache_s)


__all__ = [
    "BUCKETS_S",
    "LABEL",
    "PHASES",
    "PLANT_RX_ERROR_KINDS",
    "RUN_RX_ERROR_KINDS",
    "DaemonCollector",
    "PlantCollector",
    "bus_families",
    "by_kind",
    "capacity_family",
    "counter",
    "frame_families",
    "gauge",
    "histogram_buckets",
    "latency_family",
    "prepare",
    "serve_daemon_metrics",
    "wire_bytes",
]
