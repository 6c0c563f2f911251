"""The JSON-shaped pieces of a channel's report (see
:meth:`loader_rt.monitor.channel.ChannelAnalyzer.report` for the whole): one message's
figures, the declaration, frame-id keys."""

from __future__ import annotations

from collections import Counter
from typing import Any

from loader_rt.messages import FeelConfig
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.verdicts import REPORTED_REJECTS

__all__ = ["declared_report", "id_counts", "message_report"]


def message_report(s: MessageStats) -> dict[str, Any]:
    """The figures of one DBC message that appeared."""
    period = s.period.summary_ms()
    jitter = s.jitter.summary_ms()
    return {
        "frame_id": s.frame_id,
        "count": s.count,
        "rate_hz": round(s.rate_hz, 6),
        "cycle_ms": _ms(s.info.cycle_time_s),
        "expected_ms": _ms(s.expected_s),
        "expected_from": s.source,
        "verdict": ("periods only: no declared rate and no DBC cycle time"
                    if not s.expected_s else "judged"),
        "period_ms": {k: period[k] for k in ("p50", "p99", "max", "mean", "min")},
        "jitter_ms": {k: jitter[k] for k in ("p50", "p99", "max")},
        "late": s.late,
        "missed": s.missed,
        "lost": s.lost if s.has_counter else None,
        "lost_events": s.lost_events,
        "missed_estimated": None if s.has_counter else s.missed_estimated,
        "loss_from": "alive counter" if s.has_counter else "estimated from gaps",
        "unresolved_gaps": s.unresolved_gaps,
        "stopped": s.stops,
        "stopped_now": s.stopped_since is not None,
        "stops": [{"stopped_s": round(a, 6),
                   "resumed_s": None if b is None else round(b, 6)}
                  for a, b in s.stop_spans],
        "e2e_errors": s.e2e_errors,
        "rejected": {k: s.rejects[k] for k in REPORTED_REJECTS if s.rejects[k]},
        "e2e_status": dict(sorted(s.statuses.items())),
        "syncing": s.syncing,
        "out_of_order": s.out_of_order,
        "late_times_s": [round(t, 6) for t in s.late_times_s],
    }


def declared_report(cfg: FeelConfig | None) -> dict[str, Any] | None:
    """What the feel computer declared (None before any FeelConfig)."""
    if cfg is None:
        return None
    return {"frame_period_ms": round(cfg.frame_period_s * 1e3, 6),
            "mode": cfg.mode.name.lower(),
            "axes": [a.label for a in cfg.axes],
            "state_period_ms": round(cfg.state_period_s * 1e3, 6)}


def id_counts(counts: Counter[tuple[int, bool]]) -> dict[str, int]:
    """Frame counts by id, keyed ``0x123`` (standard) or ``0x18FF00FEx`` (extended:
    never merged with a standard id of the same number), in id order."""
    return {_id_key(i, e): n for (i, e), n in sorted(counts.items())}


def _ms(value_s: float | None) -> float | None:
    return None if not value_s else round(value_s * 1e3, 6)


def _id_key(arb_id: int, extended: bool) -> str:
    return f"0x{arb_id:08X}x" if extended else f"0x{arb_id:03X}"
