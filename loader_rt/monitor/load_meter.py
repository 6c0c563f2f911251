"""The bus load one channel's frames make: mean (typical, worst-case and unstuffed bits)
and the peak over windows of ``load_window_s`` (:class:`BusLoadMeter`).

Each frame's bits on the wire are :func:`loader_rt.monitor.busload.wire_bits`;
error frames are not counted (their length depends on when the error struck).
"""

from __future__ import annotations

import math

from loader_rt.monitor.busload import wire_bits
from loader_rt.monitor.settings import MonitorSettings

__all__ = ["BusLoadMeter"]


class BusLoadMeter:
    """Bits seen on one channel, and its peak windowed load (percent of the nominal rate)."""

    def __init__(self, settings: MonitorSettings) -> None:
        self.settings = settings
        self.bits_unstuffed = 0.0
        self.bits_actual = 0.0
        self.bits_worst = 0.0
        self._window_start = math.nan
        self._window_bits = 0.0
        self.peak_percent = math.nan
        """Highest load of a whole window so far (NaN before the first window ends)."""

    def start(self, t: float) -> None:
        """The channel's first frame (of any kind) at ``t`` opens the first window."""
        self._window_start = t

    def add(self, arbitration_id: int, data: bytes, t: float, *, extended: bool, fd: bool,
            brs: bool, remote: bool, dlc: int | None) -> None:
        """Account the bits of one frame at ``t`` (frames in time order)."""
        bits = wire_bits(arbitration_id, data, extended=extended, remote=remote, fd=fd,
                         bitrate_switch=brs, dlc=dlc, nominal_bitrate=self.settings.bitrate,
                         data_bitrate=self.settings.data_bitrate)
        self.bits_unstuffed += bits.unstuffed
        self.bits_actual += bits.actual
        self.bits_worst += bits.worst
        window = self.settings.load_window_s
        while t >= self._window_start + window:
            load = 100.0 * self._window_bits / (self.settings.bitrate * window)
            if not load <= self.peak_percent:  # NaN-safe max
                self.peak_percent = load
            self._window_start += window
            self._window_bits = 0.0
            if t >= self._window_start + 1000 * window:  # long silence: skip ahead
                self._window_start = t
        self._window_bits += bits.actual

    def mean_percent(self, duration_s: float, *, worst: bool = False,
                     unstuffed: bool = False) -> float:
        """Mean load over ``duration_s``, percent of the nominal bit rate."""
        if duration_s <= 0:
            return 0.0
        bits = self.bits_unstuffed if unstuffed else self.bits_worst if worst else self.bits_actual
        return 100.0 * bits / (self.settings.bitrate * duration_s)
