"""Rendering: a rich table for a terminal, plain lines for a pipe.

Everything here reads :meth:`Analyzer.report` (plus the latency histogram),
so what the terminal shows is exactly what ``--json`` prints.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

from rich import box
from rich.console import Console, Group, RenderableType
from rich.table import Table
from rich.text import Text

from loader_rt.monitor.analyzer import Analyzer

__all__ = ["plain_line", "render", "render_text", "sparkline"]

_BLOCKS = " ▁▂▃▄▅▆▇█"


def sparkline(counts: Sequence[int]) -> str:
    """Unicode block characters, one per value, scaled to the largest (a space for 0)."""
    top = max(counts, default=0)
    if top <= 0:
        return " " * len(counts)
    chars = []
    for c in counts:
        level = 0 if c <= 0 else max(1, round(c / top * (len(_BLOCKS) - 1)))
        chars.append(_BLOCKS[level])
    return "".join(chars)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _over_budget(msg: dict[str, Any], tolerance: float) -> bool:
    cycle = msg["cycle_ms"]
    p99 = msg["period_ms"]["p99"]
    return bool(cycle and p99 is not None and p99 > (1 + tolerance) * cycle)


def render(analyzer: Analyzer, *, title: str = "loader-rt monitor") -> RenderableType:
    """The live view: per-message table, bus load, loop latency, feel-computer timing.

    Rows turn red when a message had late, missed or E2E-failed frames or its
    p99 period is over the late budget.
    """
    report = analyzer.report()
    tolerance = report["late_tolerance"]
    table = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")
    for name, justify in (("message", "left"), ("cycle ms", "right"), ("count", "right"),
                          ("rate Hz", "right"), ("p50 ms", "right"), ("p99 ms", "right"),
                          ("max ms", "right"), ("jit99 ms", "right"), ("late", "right"),
                          ("missed", "right"), ("e2e", "right")):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for name, msg in report["messages"].items():
        bad = msg["late"] or msg["missed"] or msg["e2e_errors"] or _over_budget(msg, tolerance)
        period = msg["period_ms"]
        table.add_row(
            name, _fmt(msg["cycle_ms"], 1) if msg["cycle_ms"] else "-", str(msg["count"]),
            f"{msg['rate_hz']:.1f}", _fmt(period["p50"]), _fmt(period["p99"]),
            _fmt(period["max"]), _fmt(msg["jitter_ms"]["p99"]), str(msg["late"]),
            str(msg["missed"]), str(msg["e2e_errors"]),
            style="bold red" if bad else None,
        )
    lines: list[RenderableType] = [table]
    load = report["bus_load_percent"]
    worst = report["bus_load_percent_worst"]
    load_style = "bold red" if worst > 100 else "yellow" if load > 80 else "green"
    lines.append(Text.assemble(
        ("bus load ", "bold"), (f"{load:.1f} %", load_style),
        f" typical, {worst:.1f} % worst-case stuffing, "
        f"{report['bus_load_percent_unstuffed']:.1f} % unstuffed of "
        f"{report['bitrate'] / 1e6:g} Mbit/s over {report['duration_s']:.2f} s, "
        f"{report['frames']} frames",
    ))
    latency = report["loop_latency_ms"]
    for axis, stats in analyzer.loop_latency.items():
        if not stats.count:
            continue
        summary = latency[axis]
        hist = stats.buckets_s(24)
        upper_ms = hist[-1][0] * 1e3 if hist else 0.0
        lines.append(Text.assemble(
            (f"loop latency {axis:<5} ", "bold"),
            f"p50 {_fmt(summary['p50'])}  p99 {_fmt(summary['p99'])}  "
            f"max {_fmt(summary['max'])} ms  ",
            ("0|", "dim"), (sparkline([c for _, c in hist]), "cyan"),
            (f"|{upper_ms:.2f} ms", "dim"),
        ))
    feel = report["feel_timing"]
    if feel.get("wake_latency_ms"):
        wake, comp = feel["wake_latency_ms"], feel["compute_ms"]
        bad = feel["overruns_during_monitor"] or feel["missed_during_monitor"]
        lines.append(Text.assemble(
            ("feel computer ", "bold"),
            f"wake p99 {_fmt(wake['p99'])} max {_fmt(wake['max'])} ms, "
            f"compute p99 {_fmt(comp['p99'])} max {_fmt(comp['max'])} ms, ",
            (f"overruns +{feel['overruns_during_monitor']} missed "
             f"+{feel['missed_during_monitor']}", "bold red" if bad else "green"),
            f" (frame {feel['frame_counter']})",
        ))
    if report["absent"]:
        lines.append(Text("never seen: " + ", ".join(report["absent"]), style="dim"))
    if report["unknown_ids"]:
        ids = ", ".join(f"{k} x{v}" for k, v in report["unknown_ids"].items())
        lines.append(Text(f"ids not in the DBC: {ids}", style="yellow"))
    events = report["events"][-5:]
    for e in events:
        lines.append(Text(f"  {e['t_s']:.6f} {e['kind']:<14} {e['message']}: {e['detail']}",
                          style="red"))
    return Group(*lines)


def render_text(analyzer: Analyzer, *, width: int = 120, color: bool = False,
                title: str = "loader-rt monitor") -> str:
    """The view as a string; without ``color`` it holds no control codes (for pipes)."""
    buffer = io.StringIO()
    console = Console(file=buffer, width=width, force_terminal=color,
                      color_system="standard" if color else None, no_color=not color,
                      highlight=False)
    console.print(render(analyzer, title=title))
    return buffer.getvalue()


def plain_line(analyzer: Analyzer) -> str:
    """One status line for a pipe or a log (no control codes)."""
    report = analyzer.report()
    totals = report["totals"]
    latency = report["loop_latency_ms"]
    p99 = latency.get("p99")
    parts = [
        f"t={report['duration_s']:.2f}s",
        f"frames={report['frames']}",
        f"load={report['bus_load_percent']:.1f}%",
        f"late={totals['late']}",
        f"missed={totals['missed']}",
        f"e2e={totals['e2e']}",
        f"latency_p99={_fmt(p99)}ms",
    ]
    return " ".join(parts)
