"""Reading the monitor's JSON report in tests: one channel's block, the all-channel totals."""

from __future__ import annotations

from typing import Any


def one_channel(report: dict[str, Any]) -> dict[str, Any]:
    """The block of the only channel of ``report`` (a test of one bus)."""
    channels = report["channels"]
    assert len(channels) == 1, f"expected one channel, got {sorted(channels)}"
    return next(iter(channels.values()))
