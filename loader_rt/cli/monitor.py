"""``loader-rt monitor``: frame timing, E2E health, loop latency and bus load.

Reads a live bus (python-can's ``-i/-c/-b``) or a log file (any format
python-can reads), judges every DBC message against its declared cycle time
and shows a live table (on a terminal), plain lines (in a pipe) or JSON.

Exit codes: 0 = nothing gated occurred, 1 = a condition named in
``--fail-on`` occurred, 2 = an error (bad argument, unreadable log or DBC,
bus that cannot be opened), 130 = interrupted before a result.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from loader_rt.bus import add_bus_arguments, bus_config_from_args
from loader_rt.cli.common import non_negative_float, positive_float
from loader_rt.config import BusConfig
from loader_rt.errors import ConfigError, LogFormatError
from loader_rt.monitor.analyzer import GATES, Analyzer, MonitorSettings
from loader_rt.monitor.sources import LiveSource, log_frames

EPILOG = """\
definitions: a period over (1 + late-tolerance) x the DBC cycle time is one late frame;
such a gap of ~k cycles also counts k-1 missed frames. E2E errors = alive-counter jumps +
repeats + CRC failures + wrong lengths. Loop latency = LoaderState_<Axis> to the next
ForceCmd_/GradientCmd_<Axis>. Bus load counts each frame's real bits (47 + 8 DLC for an
11-bit id incl. the 3-bit intermission) plus its actual stuff bits (typical) or the
worst-case (34 + 8 DLC - 1) // 4 (worst).
exit codes: 0 ok, 1 a --fail-on condition occurred, 2 error, 130 interrupted.
"""


def register(subparsers: Any) -> None:
    """Add the ``monitor`` subcommand."""
    parser = subparsers.add_parser(
        "monitor",
        help="frame-timing monitor: periods, late/missed frames, E2E, loop latency, bus load",
        description="Frame-timing monitor of the control-loading bus (live or from a log).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("log", nargs="?", metavar="LOG",
                        help="log file to analyse (.blf .asc .log .csv .trc ...); "
                             "without it, monitor the live bus given by -i/-c")
    parser.add_argument("--dbc", metavar="FILE", help="DBC file (default: the packaged DBC)")
    parser.add_argument("--late-tolerance", type=non_negative_float("--late-tolerance"),
                        default=0.5, metavar="F",
                        help="a period over (1 + F) x cycle is late (default 0.5 = 50%%)")
    parser.add_argument("--duration", type=positive_float("--duration"), metavar="S",
                        help="live: stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--once", action="store_true",
                        help="no live view: print only the final summary")
    parser.add_argument("--interval", type=positive_float("--interval"), metavar="S",
                        help="print a (cumulative) status line / JSON line every S seconds "
                             "(log: of log time)")
    parser.add_argument("--json", action="store_true",
                        help="print JSON: one object at the end, or one line per --interval")
    parser.add_argument("--fail-on", metavar="LIST", default="",
                        help=f"exit 1 if any of these occurred: comma list of {', '.join(GATES)}")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="write period/latency time series and histograms "
                             "(needs pip install 'loader-rt[plots]')")
    parser.add_argument("--refresh", type=positive_float("--refresh"), default=4.0,
                        metavar="HZ", help="live view refresh rate (default 4 Hz)")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)


def parse_gates(text: str) -> list[str]:
    """``"late,e2e"`` -> ``["late", "e2e"]``; ``ConfigError`` naming an unknown one."""
    gates = [g.strip() for g in text.split(",") if g.strip()]
    unknown = [g for g in gates if g not in GATES]
    if unknown:
        raise ConfigError(f"--fail-on: unknown condition {unknown[0]!r} "
                          f"(choose from {', '.join(GATES)})")
    return gates


def _codec(dbc: str | None) -> Any:
    from loader_rt.codec import Codec

    if dbc is None:
        return Codec()
    path = Path(dbc)
    if not path.is_file():
        raise ConfigError(f"--dbc: cannot read DBC {dbc!r}: no such file")
    try:
        return Codec(dbc_path=path)
    except Exception as err:  # cantools raises parser-specific errors
        raise ConfigError(f"--dbc: cannot load DBC {dbc!r}: {err}") from err


def run(args: argparse.Namespace, *, stdout: TextIO | None = None) -> int:
    """Run the monitor; returns the exit code (see the module docstring)."""
    from loader_rt.monitor.view import render, render_text  # rich: only when monitoring

    out = stdout or sys.stdout
    gates = parse_gates(args.fail_on)
    if args.plot:
        from loader_rt.monitor.plot import _pyplot

        _pyplot()  # fail before monitoring for an hour, not after
    bus = bus_config_from_args(args, BusConfig())
    data_bitrate = getattr(args, "data_bitrate", None)
    settings = MonitorSettings(bitrate=bus.bitrate, late_tolerance=args.late_tolerance,
                               data_bitrate=int(data_bitrate) if data_bitrate else None)
    analyzer = Analyzer(_codec(args.dbc), settings)
    tty = bool(getattr(out, "isatty", lambda: False)())
    if args.log:
        _run_log(args, analyzer, out)
    else:
        _run_live(args, analyzer, bus, out, live_view=tty and not args.json and not args.once)
    if args.json:
        if not args.interval:
            print(json.dumps(analyzer.report()), file=out)
    else:
        if tty:
            from rich.console import Console

            Console(file=out).print(render(analyzer))
        else:
            out.write(render_text(analyzer))
    if args.plot:
        from loader_rt.monitor.plot import write_plot

        write_plot(analyzer, args.plot)
    occurred = analyzer.gated(gates)
    if occurred:
        print(f"loader-rt monitor: gated condition occurred: {', '.join(occurred)}",
              file=sys.stderr)
        return 1
    return 0


def _emit(args: argparse.Namespace, analyzer: Analyzer, out: TextIO, index: int) -> None:
    from loader_rt.monitor.view import plain_line
    if args.json:
        report = analyzer.report()
        report["interval"] = index
        print(json.dumps(report), file=out, flush=True)
    else:
        print(plain_line(analyzer), file=out, flush=True)


def _run_log(args: argparse.Namespace, analyzer: Analyzer, out: TextIO) -> None:
    interval = args.interval
    next_at: float | None = None
    index = 0
    n = 0
    for n, frame in enumerate(log_frames(args.log), 1):  # noqa: B007 - n counts frames
        if interval:
            if next_at is None:
                next_at = frame.timestamp_s + interval
            while frame.timestamp_s >= next_at:
                _emit(args, analyzer, out, index)
                index += 1
                next_at += interval
        analyzer.feed_frame(frame)
    if not n:
        raise LogFormatError(f"log {args.log!r} holds no CAN frames")
    if interval:
        _emit(args, analyzer, out, index)


def _run_live(args: argparse.Namespace, analyzer: Analyzer, bus: BusConfig, out: TextIO,
              *, live_view: bool) -> None:
    from loader_rt.monitor.view import render  # rich: only when monitoring
    interval = args.interval
    with LiveSource(bus) as source:
        frames = source.frames(duration_s=args.duration)
        index = 0
        next_emit = time.monotonic() + interval if interval else None
        try:
            if live_view:
                from rich.console import Console
                from rich.live import Live

                period = 1.0 / args.refresh
                next_draw = time.monotonic() + period
                with Live(render(analyzer), console=Console(file=out),
                          auto_refresh=False, transient=True) as live:
                    for frame in frames:
                        if frame is not None:
                            analyzer.feed_frame(frame)
                        now = time.monotonic()
                        if now >= next_draw:
                            live.update(render(analyzer), refresh=True)
                            next_draw = now + period
                return
            for frame in frames:
                if frame is not None:
                    analyzer.feed_frame(frame)
                if next_emit is not None and time.monotonic() >= next_emit:
                    _emit(args, analyzer, out, index)
                    index += 1
                    next_emit += interval
            if interval:
                _emit(args, analyzer, out, index)
        except KeyboardInterrupt:
            # Ctrl-C is how a live monitor normally ends: report what was seen
            if interval:
                _emit(args, analyzer, out, index)
