"""``--plot FILE.png``: period and loop-latency time series and histograms.

matplotlib is the optional extra ``plots`` and is imported only here, only
when a plot is asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from loader_rt.errors import ConfigError
from loader_rt.monitor.analyzer import Analyzer

__all__ = ["write_plot"]


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ConfigError(
            "--plot needs matplotlib: pip install 'loader-rt[plots]'"
        ) from err
    return plt


def write_plot(analyzer: Analyzer, path: str | Path, *, max_messages: int = 6) -> Path:
    """Write a PNG: periods over time, loop latency over time, and their histograms.

    The time series are the analyzer's decimated series (each point the
    largest value of its group, so spikes survive decimation).
    """
    plt = _pyplot()
    out = Path(path)
    seen = [s for s in analyzer.seen() if s.series is not None and len(s.series)]
    # the busiest messages first: those carry the loop
    seen.sort(key=lambda s: (-(s.count), s.frame_id))
    seen = seen[:max_messages]
    t0 = analyzer.first_s if analyzer.frames else 0.0
    fig, axes = plt.subplots(2, 2, figsize=(13, 8), constrained_layout=True)
    ax_period, ax_phist = axes[0]
    ax_lat, ax_lhist = axes[1]
    for stats in seen:
        assert stats.series is not None
        t, v = stats.series.points()
        ax_period.plot([x - t0 for x in t], [y * 1e3 for y in v], lw=0.8, label=stats.name)
        hist = stats.period.buckets_s(40)
        if hist:
            ax_phist.step([e * 1e3 for e, _ in hist], [c for _, c in hist], where="pre",
                          label=stats.name)
        if stats.expected_s:
            budget = (1 + analyzer.settings.late_tolerance) * stats.expected_s * 1e3
            ax_period.axhline(budget, color="red", lw=0.6, ls="--")
    ax_period.set(title="period per message (max of each decimated group)",
                  xlabel="time since first frame (s)", ylabel="period (ms)")
    ax_phist.set(title="period histogram", xlabel="period (ms)", ylabel="frames", yscale="log")
    for axis, series in analyzer.primary.latency.series.items():
        if not len(series):
            continue
        t, v = series.points()
        ax_lat.plot([x - t0 for x in t], [y * 1e3 for y in v], lw=0.8, label=axis)
        hist = analyzer.loop_latency[axis].buckets_s(40)
        if hist:
            ax_lhist.step([e * 1e3 for e, _ in hist], [c for _, c in hist], where="pre",
                          label=axis)
    ax_lat.set(title="loop latency: loader state -> feel-computer command",
               xlabel="time since first frame (s)", ylabel="latency (ms)")
    ax_lhist.set(title="loop latency histogram", xlabel="latency (ms)", ylabel="commands",
                 yscale="log")
    for ax in (ax_period, ax_phist, ax_lat, ax_lhist):
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    report = analyzer.report()
    every = report["all_channels"]
    totals = every["totals"]
    shown = analyzer.primary.name  # the series drawn are the busiest channel's
    ch = report["channels"].get(shown, {"bus_load_percent": 0.0, "bus_load_percent_worst": 0.0})
    where = f" on channel {shown}" if len(report["channels"]) > 1 else ""
    fig.suptitle(
        f"loader-rt monitor: {every['duration_s']:.2f} s, {every['frames']} frames, "
        f"bus load{where} {ch['bus_load_percent']:.1f} % "
        f"(worst {ch['bus_load_percent_worst']:.1f} %), late {totals['late']}, lost {totals['lost']}, missed (est.) "
        f"{totals['missed_estimated']}, stopped {totals['stopped']}, e2e {totals['e2e']}"
    )
    try:
        fig.savefig(out, dpi=100)
    except OSError as err:
        raise ConfigError(f"cannot write plot {str(out)!r}: {err.strerror}") from err
    finally:
        plt.close(fig)
    return out
