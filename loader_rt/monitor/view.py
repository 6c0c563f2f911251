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

__all__ = ["event_subject", "plain_line", "render", "render_text", "sparkline"]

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
    expected = msg["expected_ms"]
    p99 = msg["period_ms"]["p99"]
    return bool(expected and p99 is not None and p99 > (1 + tolerance) * expected)


_SOURCE = {"declared": "decl", "dbc": "dbc", "override": "set", "pending": "?", "profile": "prof",
           "none": ""}


def _loss_cells(msg: dict[str, Any]) -> tuple[str, str]:
    lost = "-" if msg["lost"] is None else str(msg["lost"])
    missed = "-" if msg["missed_estimated"] is None else f"~{msg['missed_estimated']}"
    return lost, missed


def _channel_lines(ch: dict[str, Any], name: str, tolerance: float,
                   title: str) -> list[RenderableType]:
    table = Table(title=title if not name else f"{title}: channel {name}",
                  box=box.SIMPLE_HEAD, title_justify="left")
    for col, justify in (("message", "left"), ("expect ms", "right"), ("count", "right"),
                         ("rate Hz", "right"), ("p50 ms", "right"), ("p99 ms", "right"),
                         ("max ms", "right"), ("jit99 ms", "right"), ("late", "right"),
                         ("lost", "right"), ("missed~", "right"), ("stopped", "right"),
                         ("e2e", "right")):
        table.add_column(col, justify=justify,  # type: ignore[arg-type]
                         no_wrap=col in ("message", "expect ms"))
    for msg_name, msg in ch["messages"].items():
        bad = (msg["late"] or msg["lost"] or msg["missed_estimated"] or msg["stopped"]
               or msg["e2e_errors"] or _over_budget(msg, tolerance))
        period = msg["period_ms"]
        expected = (f"{msg['expected_ms']:g} {_SOURCE[msg['expected_from']]}".strip()
                    if msg["expected_ms"] else "- none")
        lost, missed = _loss_cells(msg)
        stopped = str(msg["stopped"]) + ("*" if msg["stopped_now"] else "")
        table.add_row(
            msg_name, expected, str(msg["count"]),
            f"{msg['rate_hz']:.1f}", _fmt(period["p50"]), _fmt(period["p99"]),
            _fmt(period["max"]), _fmt(msg["jitter_ms"]["p99"]), str(msg["late"]),
            lost, missed, stopped, str(msg["e2e_errors"]),
            style="bold red" if bad else None,
        )
    lines: list[RenderableType] = [table]
    declared = ch["declared"]
    if declared:
        lines.append(Text(f"feel computer declares T = {declared['frame_period_ms']:g} ms, "
                          f"{declared['mode']} mode, axes {', '.join(declared['axes'])}",
                          style="dim"))
    if any(m["expected_from"] == "none" for m in ch["messages"].values()):
        lines.append(Text("expect '- none': no declared rate and no DBC cycle time: periods "
                          "only, no late/missed/stopped verdict", style="dim"))
    load = ch["bus_load_percent"]
    worst = ch["bus_load_percent_worst"]
    load_style = "bold red" if worst > 100 else "yellow" if load > 80 else "green"
    lines.append(Text.assemble(
        ("bus load ", "bold"), (f"{load:.1f} %", load_style),
        f" typical, {worst:.1f} % worst-case stuffing, "
        f"{ch['bus_load_percent_unstuffed']:.1f} % unstuffed over {ch['duration_s']:.2f} s, "
        f"{ch['frames']} frames",
        (" (low sample: too few frames or under a second to mean much)", "yellow")
        if ch["bus_load_low_sample"] else "",
    ))
    remote = sum(ch["remote_frames"].values())
    if ch["error_frames"] or remote:
        lines.append(Text(f"error frames {ch['error_frames']}, remote (RTR) frames {remote}"
                          + (": " + ", ".join(f"{k} x{v}" for k, v in
                                              ch["remote_frames"].items()) if remote else ""),
                          style="bold red" if ch["error_frames"] else "yellow"))
    latency = ch["loop_latency_ms"]
    for axis, summary in latency.items():
        if not isinstance(summary, dict):
            continue
        lines.append(Text.assemble(
            (f"loop latency {axis:<5} ", "bold"),
            f"p50 {_fmt(summary['p50'])}  p99 {_fmt(summary['p99'])}  "
            f"max {_fmt(summary['max'])} ms",
        ))
    feel = ch["feel_timing"]
    if feel.get("wake_latency_ms"):
        wake, comp = feel["wake_latency_ms"], feel["compute_ms"]
        bad_feel = feel["overruns_during_monitor"] or feel["missed_during_monitor"]
        lines.append(Text.assemble(
            ("feel computer ", "bold"),
            f"wake p99 {_fmt(wake['p99'])} max {_fmt(wake['max'])} ms, "
            f"compute p99 {_fmt(comp['p99'])} max {_fmt(comp['max'])} ms, ",
            (f"overruns +{feel['overruns_during_monitor']} missed "
             f"+{feel['missed_during_monitor']}", "bold red" if bad_feel else "green"),
            f" (frame {feel['frame_counter']})",
        ))
    if ch["absent"]:
        lines.append(Text("expected, never seen: " + ", ".join(ch["absent"]), style="yellow"))
    if ch["unknown_ids"]:
        ids = ", ".join(f"{k} x{v}" for k, v in list(ch["unknown_ids"].items())[:12])
        more = len(ch["unknown_ids"]) - 12
        lines.append(Text(f"ids not in the DBC (x = extended): {ids}"
                          + (f" and {more} more" if more > 0 else ""), style="yellow"))
    return lines


def render(analyzer: Analyzer, *, title: str = "loader-rt monitor") -> RenderableType:
    """The live view: per channel a message table, bus load, frame kinds, loop latency,
    feel-computer timing; then the latest events.

    Rows turn red when a message had late, lost, missed, stopped or E2E-failed
    frames or its p99 period is over the late budget. ``lost`` is counted from
    the alive counter, ``missed~`` estimated from gaps (messages without one).
    """
    report = analyzer.report()
    tolerance = report["late_tolerance"]
    lines: list[RenderableType] = []
    channels = report["channels"]
    if not channels:
        lines.append(Text(f"{title}: no CAN frame seen", style="bold red"))
    for name, ch in channels.items():
        lines.extend(_channel_lines(ch, name if len(channels) > 1 else "", tolerance, title))
    absent = report["all_channels"]["absent"]
    if absent and not channels:
        lines.append(Text("expected, never seen: " + ", ".join(absent), style="yellow"))
    if report["truncated"] is not None:
        lines.append(Text(f"log {report['truncated']['verdict']}", style="bold red"))
    for e in report["events"][-5:]:
        lines.append(Text(f"  {e['t_s']:.6f} {e['kind']:<16} "
                          f"{event_subject(e, several=len(channels) > 1)}: {e['detail']}",
                          style="red"))
    return Group(*lines)


def event_subject(event: dict[str, Any], *, several: bool) -> str:
    """``Message`` on one channel, ``Message@channel`` with several."""
    return f"{event['message']}@{event['channel']}" if several else event["message"]


def render_text(analyzer: Analyzer, *, width: int = 160, color: bool = False,
                title: str = "loader-rt monitor") -> str:
    """The view as a string; without ``color`` it holds no control codes (for pipes)."""
    buffer = io.StringIO()
    console = Console(file=buffer, width=width, force_terminal=color,
                      color_system="standard" if color else None, no_color=not color,
                      highlight=False)
    console.print(render(analyzer, title=title))
    return buffer.getvalue()


def plain_line(analyzer: Analyzer) -> str:
    """One status line for a pipe or a log (no control codes): the all-channel totals,
    then each channel's bus load and worst loop latency."""
    report = analyzer.report()
    every = report["all_channels"]
    totals = every["totals"]
    channels = report["channels"]
    loads = ",".join(f"{name}:{ch['bus_load_percent']:.1f}%" if len(channels) > 1
                     else f"{ch['bus_load_percent']:.1f}%" for name, ch in channels.items())
    p99s = [ch["loop_latency_ms"].get("p99") for ch in channels.values()]
    p99 = max((v for v in p99s if v is not None), default=None)
    parts = [
        f"t={every['duration_s']:.2f}s",
        f"frames={every['frames']}",
        f"load={loads or '0.0%'}",
        f"late={totals['late']}",
        f"lost={totals['lost']}",
        f"missed_est={totals['missed_estimated']}",
        f"stopped={totals['stopped']}",
        f"e2e={totals['e2e']}",
        f"errors={totals['errors']}",
        f"rtr={totals['remote']}",
        f"latency_p99={_fmt(p99)}ms",
    ]
    if len(channels) > 1:
        parts.insert(2, f"channels={len(channels)}")
    if report["truncated"] is not None:
        parts.append("truncated=1")
    return " ".join(parts)
