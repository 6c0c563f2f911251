"""Synthetic control-loading traffic for the monitor tests (and its own sanity checks).

Real frames (encoded by loader_rt.codec, so counters and CRCs are genuine) for
every message streamed in a command mode, at exactly the DBC cycle times.
Timestamps are built from integer microseconds so periods are exact.
Other monitor test modules import :func:`clean_traffic` and :func:`write_log`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from pathlib import Path

import pytest

from loader_rt.bus import make_frame, open_log_writer
from loader_rt.codec import Codec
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
from loader_rt.monitor.analyzer import Frame

T0_S = 1000.0
LATENCY_US = {  # offset of each message kind after the loader state of the same cycle
    LoaderState: 0, GradientCommand: 300, ForceCommand: 300, CentreCommand: 350,
    ControlCommand: 400, FeelTiming: 450, FeelConfig: 500,
}


def _sample(kind: type, axis: Axis | None, k: int, mode: CommandMode) -> Message:
    s = math.sin(0.013 * k + (axis or 0))
    if kind is LoaderState:
        assert axis is not None
        return LoaderState(axis, 0.05 * s, 0.4 * s, 30.0 * s, True, mode, False, False)
    if kind is GradientCommand:
        assert axis is not None
        return GradientCommand(axis, 1750.0 + 10 * s, 25.0, 5.0 * s)
    if kind is ForceCommand:
        assert axis is not None
        return ForceCommand(axis, 40.0 * s)
    if kind is CentreCommand:
        assert axis is not None
        return CentreCommand(axis, 0.01 * s)
    if kind is ControlCommand:
        assert axis is not None
        return ControlCommand(axis, ControlRequest.NONE, mode)
    if kind is FeelConfig:  # the rate these frames are made at: the DBC's fastest, 1 ms
        return FeelConfig(0.001, mode, True, True, True, 0.001)
    assert kind is FeelTiming
    return FeelTiming(k * 10 % 65536, 20 + k % 7, 120 + k % 11, 0, 0)


def clean_traffic(duration_s: float = 0.5, *, mode: CommandMode = CommandMode.GRADIENT,
                  axes: Iterable[Axis] = tuple(Axis), t0_s: float = T0_S,
                  codec: Codec | None = None) -> list[Frame]:
    """Frames of every message streamed in ``mode``, at exact DBC cycle times, sorted."""
    codec = codec or Codec()
    wanted_axes = set(axes)
    schedule: list[tuple[int, int, type, Axis | None]] = []
    for info in codec.messages():
        if not info.cycle_time_s or info.streamed_in not in (None, mode):
            continue
        if info.axis is not None and info.axis not in wanted_axes:
            continue
        cycle_us = round(info.cycle_time_s * 1e6)
        n = round(duration_s * 1e6) // cycle_us
        offset = LATENCY_US[info.message_type]
        for k in range(n):
            schedule.append((k * cycle_us + offset, info.frame_id, info.message_type, info.axis))
    schedule.sort(key=lambda e: (e[0], e[1]))
    frames = []
    counts: dict[int, int] = {}
    for t_us, _fid, kind, axis in schedule:
        k = counts.get(_fid, 0)
        counts[_fid] = k + 1
        arb_id, data = codec.encode(_sample(kind, axis, k, mode))
        frames.append(Frame(arb_id, data, t0_s + t_us * 1e-6))
    return frames


def write_log(frames: Iterable[Frame], path: Path) -> Path:
    """Write ``frames`` with loader_rt.bus.open_log_writer (format from the suffix)."""
    writer = open_log_writer(path)
    try:
        for f in frames:
            writer(make_frame(f.arbitration_id, f.data, timestamp=f.timestamp_s))
    finally:
        writer.stop()
    return path


def test_generator_makes_every_gradient_mode_message_at_its_cycle() -> None:
    codec = Codec()
    frames = clean_traffic(0.1, codec=codec)
    by_id: dict[int, list[float]] = {}
    for f in frames:
        by_id.setdefault(f.arbitration_id, []).append(f.timestamp_s)
    names = {codec.message_name(i) for i in by_id}
    assert "LoaderState_Pitch" in names and "FeelTiming" in names
    assert not any(n.startswith("ForceCmd") for n in names)
    for arb_id, times in by_id.items():
        cycle = codec.cycle_time_s(arb_id)
        assert cycle is not None
        assert len(times) == round(0.1 / cycle)
        assert all(b - a == pytest.approx(cycle, abs=1e-9) for a, b in itertools.pairwise(times))


def test_generator_frames_decode_cleanly() -> None:
    receiver = Codec()
    for f in clean_traffic(0.05):
        receiver.decode(f.arbitration_id, f.data)
    assert receiver.counter_jumps == 0
    assert sum(receiver.rejected.values()) == 0
