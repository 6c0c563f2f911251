"""The frame-timing analyzer: frames in (with their bus timestamps), statistics out.

Feed it every frame seen on the bus, in timestamp order, from a live bus, a
log file or in-process from the daemon::

    analyzer = Analyzer(Codec())
    analyzer.feed(arbitration_id, data, timestamp_s)
    report = analyzer.report()          # the JSON-shaped dict

Definitions (per message with a DBC cycle time ``c``; tolerance ``tau``):

- *period*: time between consecutive frames of the message.
- *late*: a period longer than ``(1 + tau) c``. One late frame per such gap.
- *missed*: a late gap of ``p`` spans ``k = round(p / c)`` cycles, of which
  ``k - 1`` had no frame at all. So one lost frame counts late 1, missed 1;
  a frame delayed by more than ``tau c`` but less than ``c / 2`` counts late 1,
  missed 0 (with ``tau >= 0.5`` such a delay cannot be told from a lost frame
  by one period alone and also counts missed 1).
- *jitter*: ``|p - c|``.
- E2E (messages with a counter/CRC): ``counter_jumps`` (events; ``frames_lost``
  is the sum of the skipped counter values), ``counter_repeats`` (the same
  counter again: a stale frame; the expected counter does not advance),
  ``crc_errors`` (the counter of a frame that fails its CRC is not trusted:
  the expected counter advances by one), ``length_errors``.
- *loop latency* per axis: from a ``LoaderState_<Axis>`` frame to the next
  ``ForceCmd_<Axis>``/``GradientCmd_<Axis>`` frame; if several state frames
  come before the command, the newest one counts (the command can only answer
  the newest state), so the figure is the age of the newest state at the
  moment the command appears.
- *bus load*: bits of all frames (see :mod:`loader_rt.monitor.busload`)
  divided by ``bitrate * (t_last - t_first)``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from loader_rt.codec import P01_COUNTER_MODULUS
from loader_rt.messages import FeelTiming
from loader_rt.monitor.busload import frame_bits
from loader_rt.monitor.stats import DecimatedSeries, DurationStats, Event, EventLog

__all__ = [
    "GATES",
    "Analyzer",
    "Frame",
    "MessageStats",
    "MonitorSettings",
]

GATES = ("late", "missed", "e2e")
"""Conditions ``--fail-on`` can gate on."""

_AXIS_LABELS = ("pitch", "roll", "yaw")


class Frame(NamedTuple):
    """A frame as the monitor sees it (what python-can's ``Message`` carries)."""

    arbitration_id: int
    data: bytes
    timestamp_s: float
    is_extended_id: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    is_remote: bool = False
    is_error: bool = False


class CodecLike(Protocol):
    """What the analyzer needs of :class:`loader_rt.codec.Codec`."""

    def messages(self) -> Any: ...
    def inspect(self, arbitration_id: int, data: bytes) -> Any: ...
    def decode(self, arbitration_id: int, data: bytes) -> Any: ...


@dataclass(frozen=True)
class MonitorSettings:
    """How the analyzer judges the traffic."""

    bitrate: int = 1_000_000
    """Nominal bit rate of the bus, bit/s (bus load is a percentage of it)."""
    data_bitrate: int | None = None
    """CAN FD data-phase bit rate, bit/s (None: same as ``bitrate``)."""
    late_tolerance: float = 0.5
    """A period over ``(1 + late_tolerance) * cycle`` is late."""
    max_events: int = 200
    """Most recent events kept (totals are always complete)."""
    event_times_per_message: int = 20
    """Most recent late/missed times kept per message."""
    series_points: int = 2000
    """Points kept per time series (for ``--plot``); 0 disables the series."""
    load_window_s: float = 1.0
    """Window of the peak bus-load figure."""

    def __post_init__(self) -> None:
        from loader_rt.errors import ConfigError

        if self.bitrate <= 0:
            raise ConfigError(f"bitrate must be positive, got {self.bitrate}")
        if not (math.isfinite(self.late_tolerance) and self.late_tolerance >= 0):
            raise ConfigError(f"late tolerance must be >= 0, got {self.late_tolerance}")
        if self.load_window_s <= 0:
            raise ConfigError(f"load window must be positive, got {self.load_window_s}")


@dataclass
class MessageStats:
    """Everything tracked for one DBC message."""

    name: str
    frame_id: int
    cycle_s: float | None
    has_e2e: bool
    counter_modulus: int | None
    axis: str | None
    count: int = 0
    first_s: float = math.nan
    last_s: float = math.nan
    period: DurationStats = field(default_factory=DurationStats)
    jitter: DurationStats = field(default_factory=DurationStats)
    late: int = 0
    missed: int = 0
    out_of_order: int = 0
    counter_jumps: int = 0
    frames_lost: int = 0
    counter_repeats: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    invalid_counters: int = 0
    last_counter: int | None = None
    late_times_s: deque[float] = field(default_factory=lambda: deque(maxlen=20))
    missed_times_s: deque[float] = field(default_factory=lambda: deque(maxlen=20))
    series: DecimatedSeries | None = None

    @property
    def e2e_errors(self) -> int:
        """Counter jumps + repeats + invalid counters + CRC errors + length errors."""
        return (self.counter_jumps + self.counter_repeats + self.invalid_counters
                + self.crc_errors + self.length_errors)

    @property
    def rate_hz(self) -> float:
        """Frames per second between the first and the last frame."""
        span = self.last_s - self.first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


class Analyzer:
    """Consumes frames, tracks timing, E2E health, loop latency and bus load.

    Parameters
    ----------
    codec
        A :class:`loader_rt.codec.Codec` (its DBC names the messages, gives
        their cycle times and E2E layout). Its receive-side counter state is
        used only to decode ``FeelTiming``.
    settings
        Tolerances and the bus bit rate.
    """

    def __init__(self, codec: CodecLike, settings: MonitorSettings | None = None) -> None:
        self.codec = codec
        self.settings = settings or MonitorSettings()
        self._by_id: dict[int, MessageStats] = {}
        self._state_ids: dict[int, str] = {}
        self._command_ids: dict[int, str] = {}
        self._timing_ids: set[int] = set()
        for info in codec.messages():
            stats = MessageStats(
                name=info.name,
                frame_id=info.frame_id,
                cycle_s=info.cycle_time_s,
                has_e2e=bool(info.has_e2e),
                counter_modulus=_counter_modulus(info),
                axis=_axis_label(info),
            )
            stats.late_times_s = deque(maxlen=self.settings.event_times_per_message)
            stats.missed_times_s = deque(maxlen=self.settings.event_times_per_message)
            if self.settings.series_points:
                stats.series = DecimatedSeries(self.settings.series_points)
            self._by_id[info.frame_id] = stats
            if stats.axis is not None:
                if info.name.startswith("LoaderState"):
                    self._state_ids[info.frame_id] = stats.axis
                elif info.name.startswith(("ForceCmd", "GradientCmd")):
                    self._command_ids[info.frame_id] = stats.axis
            if info.name.startswith("FeelTiming"):
                self._timing_ids.add(info.frame_id)
        self.events = EventLog(self.settings.max_events)
        self.unknown_ids: dict[int, int] = {}
        self.error_frames = 0
        self.frames = 0
        self.first_s = math.nan
        self.last_s = math.nan
        self.bits_unstuffed = 0.0
        self.bits_actual = 0.0
        self.bits_worst = 0.0
        self._window_start = math.nan
        self._window_bits = 0.0
        self.load_windows: deque[float] = deque(maxlen=600)
        """Bus load (actual stuffing) of each completed window, percent."""
        self.peak_load_percent = math.nan
        self._pending_state: dict[str, float] = {}
        self.loop_latency: dict[str, DurationStats] = {a: DurationStats(1.0) for a in
                                                        sorted(set(self._state_ids.values()))}
        self.loop_latency_all = DurationStats(1.0)
        self.latency_series: dict[str, DecimatedSeries] = (
            {a: DecimatedSeries(self.settings.series_points) for a in self.loop_latency}
            if self.settings.series_points else {}
        )
        self.wake_latency = DurationStats(1.0)
        self.compute = DurationStats(1.0)
        self.feel_frames = 0
        self.feel_decode_errors = 0
        self.feel_latest: Any = None
        self._overruns_mod = _wrap_modulus(codec, "overruns")
        self._missed_mod = _wrap_modulus(codec, "missed")
        self.feel_overruns = 0
        """Overruns the feel computer reported while monitored (unwrapped)."""
        self.feel_missed = 0
        """Frames the feel computer reported missed while monitored (unwrapped)."""

    # ----------------------------------------------------------------- feeding

    def feed(
        self,
        arbitration_id: int,
        data: bytes,
        timestamp_s: float,
        *,
        is_extended_id: bool = False,
        is_fd: bool = False,
        bitrate_switch: bool = False,
        is_remote: bool = False,
    ) -> None:
        """Account one frame seen on the bus at ``timestamp_s`` (the bus's own time).

        This is the in-process API: the daemon calls it for every frame it
        sends or receives, with the frame's timestamp in seconds.
        """
        self.frames += 1
        if self.frames == 1:
            self.first_s = timestamp_s
            self._window_start = timestamp_s
        self.last_s = max(self.last_s, timestamp_s) if self.frames > 1 else timestamp_s
        self._account_bits(arbitration_id, data, timestamp_s, is_extended_id, is_fd,
                           bitrate_switch, is_remote)
        stats = None if is_extended_id else self._by_id.get(arbitration_id)
        if stats is None:
            self.unknown_ids[arbitration_id] = self.unknown_ids.get(arbitration_id, 0) + 1
            return
        self._timing(stats, timestamp_s)
        if stats.has_e2e:
            self._e2e(stats, arbitration_id, data, timestamp_s)
        if arbitration_id in self._state_ids:
            self._pending_state[self._state_ids[arbitration_id]] = timestamp_s
        elif arbitration_id in self._command_ids:
            axis = self._command_ids[arbitration_id]
            sent = self._pending_state.pop(axis, None)
            if sent is not None:
                latency = timestamp_s - sent
                self.loop_latency[axis].record(latency)
                self.loop_latency_all.record(latency)
                if axis in self.latency_series:
                    self.latency_series[axis].add(timestamp_s, latency)
        elif arbitration_id in self._timing_ids:
            self._feel_timing(arbitration_id, data)

    def feed_frame(self, frame: Any) -> None:
        """Account a :class:`Frame` or a python-can ``Message`` (duck-typed)."""
        if getattr(frame, "is_error_frame", False) or getattr(frame, "is_error", False):
            self.error_frames += 1
            return
        timestamp = getattr(frame, "timestamp_s", None)
        if timestamp is None:
            timestamp = frame.timestamp
        self.feed(
            frame.arbitration_id,
            bytes(frame.data),
            float(timestamp),
            is_extended_id=bool(frame.is_extended_id),
            is_fd=bool(frame.is_fd),
            bitrate_switch=bool(frame.bitrate_switch),
            is_remote=bool(getattr(frame, "is_remote_frame", False)
                           or getattr(frame, "is_remote", False)),
        )

    def feed_all(self, frames: Iterable[Any]) -> int:
        """Feed every frame of ``frames``; returns how many were fed."""
        n = 0
        for frame in frames:
            self.feed_frame(frame)
            n += 1
        return n

    # ----------------------------------------------------------------- internals

    def _account_bits(self, arbitration_id: int, data: bytes, t: float, extended: bool,
                      fd: bool, brs: bool, remote: bool) -> None:
        bits = frame_bits(arbitration_id, data, extended=extended, remote=remote, fd=fd,
                          bitrate_switch=brs, nominal_bitrate=self.settings.bitrate,
                          data_bitrate=self.settings.data_bitrate)
        self.bits_unstuffed += bits.unstuffed
        self.bits_actual += bits.actual
        self.bits_worst += bits.worst
        window = self.settings.load_window_s
        while t >= self._window_start + window:
            load = 100.0 * self._window_bits / (self.settings.bitrate * window)
            self.load_windows.append(load)
            if not load <= self.peak_load_percent:  # NaN-safe max
                self.peak_load_percent = load
            self._window_start += window
            self._window_bits = 0.0
            if t >= self._window_start + 1000 * window:  # long silence: skip ahead
                self._window_start = t
        self._window_bits += bits.actual

    def _timing(self, stats: MessageStats, t: float) -> None:
        stats.count += 1
        if stats.count == 1:
            stats.first_s = stats.last_s = t
            return
        period = t - stats.last_s
        if period < 0:
            stats.out_of_order += 1
            return
        stats.last_s = t
        stats.period.record(period)
        if stats.series is not None:
            stats.series.add(t, period)
        cycle = stats.cycle_s
        if not cycle:
            return
        stats.jitter.record(abs(period - cycle))
        if period > (1.0 + self.settings.late_tolerance) * cycle:
            stats.late += 1
            stats.late_times_s.append(t)
            slots = round(period / cycle)
            detail = f"period {period * 1e3:.3f} ms (cycle {cycle * 1e3:g} ms)"
            self.events.add(Event(t, "late", stats.name, detail))
            if slots >= 2:
                stats.missed += slots - 1
                stats.missed_times_s.append(t)
                self.events.add(Event(t, "missed", stats.name,
                                      f"{slots - 1} frame(s) missing before this one",
                                      slots - 1))

    def _e2e(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float) -> None:
        check = self.codec.inspect(arbitration_id, data)
        if check.length_ok is False:
            stats.length_errors += 1
            self.events.add(Event(t, "length", stats.name, f"{len(data)} data bytes"))
            return
        modulus = stats.counter_modulus
        if check.crc_ok is False:
            stats.crc_errors += 1
            self.events.add(Event(t, "crc", stats.name, "E2E CRC does not match"))
            if stats.last_counter is not None and modulus:
                stats.last_counter = (stats.last_counter + 1) % modulus
            return
        counter = check.counter
        if counter is None or not modulus:
            return
        if counter >= modulus:
            stats.invalid_counters += 1
            self.events.add(Event(t, "counter_invalid", stats.name,
                                  f"alive counter {counter} is invalid"))
            if stats.last_counter is not None:
                stats.last_counter = (stats.last_counter + 1) % modulus
            return
        last = stats.last_counter
        if last is not None:
            step = (counter - last) % modulus
            if step == 0:
                stats.counter_repeats += 1
                self.events.add(Event(t, "counter_repeat", stats.name,
                                      f"counter {counter} again"))
                return
            if step != 1:
                stats.counter_jumps += 1
                stats.frames_lost += step - 1
                self.events.add(Event(t, "counter_jump", stats.name,
                                      f"counter {last} -> {counter}", step - 1))
        stats.last_counter = counter

    def _feel_timing(self, arbitration_id: int, data: bytes) -> None:
        try:
            timing = self.codec.decode(arbitration_id, data)
        except ValueError:  # CodecError/FrameError: already counted by the E2E check
            self.feel_decode_errors += 1
            return
        self.feel_frames += 1
        previous = self.feel_latest
        if previous is not None:
            # cumulative counts sent modulo 2^length (DBC CounterWraps): unwrap
            self.feel_overruns += (timing.overruns - previous.overruns) % self._overruns_mod
            self.feel_missed += (timing.missed - previous.missed) % self._missed_mod
        self.feel_latest = timing
        self.wake_latency.record(timing.wake_latency_us * 1e-6)
        self.compute.record(timing.compute_us * 1e-6)

    # ----------------------------------------------------------------- results

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame (frame timestamps)."""
        return self.last_s - self.first_s if self.frames > 1 else 0.0

    def bus_load_percent(self, *, worst: bool = False, unstuffed: bool = False) -> float:
        """Mean bus load over :attr:`duration_s`, percent of the nominal bit rate."""
        duration = self.duration_s
        if duration <= 0:
            return 0.0
        bits = self.bits_unstuffed if unstuffed else self.bits_worst if worst else self.bits_actual
        return 100.0 * bits / (self.settings.bitrate * duration)

    def seen(self) -> list[MessageStats]:
        """Statistics of the DBC messages that appeared, in frame-id order."""
        return [s for _, s in sorted(self._by_id.items()) if s.count]

    def absent(self) -> list[str]:
        """DBC messages with a cycle time that never appeared."""
        return [s.name for _, s in sorted(self._by_id.items()) if not s.count and s.cycle_s]

    def message(self, name: str) -> MessageStats:
        """Statistics of the DBC message ``name`` (``KeyError`` if unknown)."""
        for stats in self._by_id.values():
            if stats.name == name:
                return stats
        raise KeyError(name)

    def totals(self) -> dict[str, int]:
        """Late, missed and E2E error totals over all messages."""
        seen = self.seen()
        return {
            "late": sum(s.late for s in seen),
            "missed": sum(s.missed for s in seen),
            "e2e": sum(s.e2e_errors for s in seen),
        }

    def gated(self, conditions: Iterable[str]) -> list[str]:
        """Those of ``conditions`` (names from :data:`GATES`) that occurred."""
        totals = self.totals()
        return [c for c in conditions if totals[c] > 0]

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary (see ``loader-rt monitor --help``)."""
        messages: dict[str, Any] = {}
        for s in self.seen():
            period = s.period.summary_ms()
            jitter = s.jitter.summary_ms()
            messages[s.name] = {
                "frame_id": s.frame_id,
                "count": s.count,
                "rate_hz": round(s.rate_hz, 6),
                "cycle_ms": None if s.cycle_s is None else round(s.cycle_s * 1e3, 6),
                "period_ms": {k: period[k] for k in ("p50", "p99", "max", "mean", "min")},
                "jitter_ms": {k: jitter[k] for k in ("p50", "p99", "max")},
                "late": s.late,
                "missed": s.missed,
                "e2e_errors": s.e2e_errors,
                "counter_jumps": s.counter_jumps,
                "frames_lost": s.frames_lost,
                "counter_repeats": s.counter_repeats,
                "crc_errors": s.crc_errors,
                "length_errors": s.length_errors,
                "invalid_counters": s.invalid_counters,
                "out_of_order": s.out_of_order,
                "late_times_s": [round(t, 6) for t in s.late_times_s],
                "missed_times_s": [round(t, 6) for t in s.missed_times_s],
            }
        latency: dict[str, Any] = dict(self.loop_latency_all.summary_ms())
        for axis, stats in self.loop_latency.items():
            if stats.count:
                latency[axis] = stats.summary_ms()
        feel: dict[str, Any] = {"frames": self.feel_frames,
                                "decode_errors": self.feel_decode_errors}
        if self.feel_latest is not None:
            latest = self.feel_latest
            feel.update({
                "wake_latency_ms": self.wake_latency.summary_ms(),
                "compute_ms": self.compute.summary_ms(),
                "frame_counter": latest.frame_counter,
                "overruns": latest.overruns,
                "missed": latest.missed,
                "overruns_during_monitor": self.feel_overruns,
                "missed_during_monitor": self.feel_missed,
            })
        return {
            "duration_s": round(self.duration_s, 6),
            "frames": self.frames,
            "bus_load_percent": round(self.bus_load_percent(), 4),
            "bus_load_percent_worst": round(self.bus_load_percent(worst=True), 4),
            "bus_load_percent_unstuffed": round(self.bus_load_percent(unstuffed=True), 4),
            "bus_load_percent_peak": (None if math.isnan(self.peak_load_percent)
                                      else round(self.peak_load_percent, 4)),
            "bitrate": self.settings.bitrate,
            "late_tolerance": self.settings.late_tolerance,
            "messages": messages,
            "absent": self.absent(),
            "unknown_ids": {f"0x{i:03X}": n for i, n in sorted(self.unknown_ids.items())},
            "error_frames": self.error_frames,
            "loop_latency_ms": latency,
            "feel_timing": feel,
            "totals": self.totals(),
            "events": [
                {"t_s": round(e.timestamp_s, 6), "kind": e.kind, "message": e.message,
                 "detail": e.detail, "count": e.count}
                for e in self.events
            ],
        }


def _axis_label(info: Any) -> str | None:
    axis = getattr(info, "axis", None)
    if axis is not None:
        label = getattr(axis, "label", None)
        return str(label) if label is not None else str(axis).lower()
    suffix = info.name.rsplit("_", 1)[-1].lower()
    return suffix if suffix in _AXIS_LABELS else None


def _counter_modulus(info: Any) -> int | None:
    """How many values the E2E alive counter takes before wrapping (Profile 1: 15)."""
    return P01_COUNTER_MODULUS if info.has_e2e else None


def _wrap_modulus(codec: Any, field: str) -> int:
    """Modulus of a wrapping FeelTiming counter, from the DBC (64 if it does not say)."""
    try:
        value = codec.counter_modulus(FeelTiming, field)
    except (AttributeError, ValueError):
        return 64
    return int(value) if value else 64
