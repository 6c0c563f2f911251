"""How the monitor judges the traffic: tolerances, expected-period sources, the bus's
bit rates and how much it keeps (:class:`MonitorSettings`, validated once).

Read by the analyzer and by every room of a channel (:mod:`loader_rt.monitor.channel`);
it imports nothing of the monitor, so none of them imports another to reach it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from loader_rt.e2e import P01Config
from loader_rt.errors import ConfigError

__all__ = ["MonitorSettings"]


@dataclass(frozen=True)
class MonitorSettings:
    """How the analyzer judges the traffic."""

    bitrate: int = 1_000_000
    """Nominal bit rate of the bus, bit/s (bus load is a percentage of it)."""
    data_bitrate: int | None = None
    """CAN FD data-phase bit rate, bit/s (None: same as ``bitrate``)."""
    late_tolerance: float = 0.5
    """A frame more than ``late_tolerance`` cycles after its expected time is late."""
    stop_cycles: float = 3.0
    """A message silent for more than ``stop_cycles + late_tolerance`` cycles is stopped."""
    cycle_overrides: tuple[tuple[str, float], ...] = ()
    """``(message name, expected period in s)`` pairs that replace every other source."""
    use_declared: bool = True
    """Judge the feel computer's messages against the rate it declares in FeelConfig."""
    declaration_grace_s: float = 1.5
    """How long to wait for a FeelConfig before judging against the DBC (1 s + 50 %)."""
    e2e: P01Config = field(default_factory=P01Config)
    """E2E P01 receiver parameters: the feel computer's (the daemon's default)."""
    max_events: int = 200
    """Most recent events kept (totals are always complete)."""
    event_times_per_message: int = 20
    """Most recent late times and stop spans kept per message."""
    series_points: int = 2000
    """Points kept per time series (for ``--plot``); 0 disables the series."""
    load_window_s: float = 1.0
    """Window of the peak bus-load figure."""

    def __post_init__(self) -> None:
        if self.bitrate <= 0:
            raise ConfigError(f"bitrate must be positive, got {self.bitrate}")
        if not (math.isfinite(self.late_tolerance) and self.late_tolerance >= 0):
            raise ConfigError(f"late tolerance must be >= 0, got {self.late_tolerance}")
        if not (math.isfinite(self.stop_cycles) and self.stop_cycles >= 1):
            raise ConfigError(f"stop cycles must be >= 1, got {self.stop_cycles}")
        if self.load_window_s <= 0:
            raise ConfigError(f"load window must be positive, got {self.load_window_s}")
        for name, period in self.cycle_overrides:
            if not (math.isfinite(period) and period > 0):
                raise ConfigError(f"--cycle {name}: the period must be positive, got {period}")
