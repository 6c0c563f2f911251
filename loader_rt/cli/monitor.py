"""``loader-rt monitor``: frame timing, loss, timeouts, E2E health, loop latency, bus load.

Reads a live bus (python-can's ``-i/-c/-b``, which must be given) or a log file
(any format python-can reads, ``.gz`` compressed, or ``-`` for standard
input), judges every DBC message against the rate its sender declares
(FeelConfig), the DBC or ``--cycle``, and shows a live table (on a terminal),
plain lines (in a pipe) or JSON.

Exit codes: 0 = nothing gated occurred, 1 = a condition named in
``--fail-on`` occurred, 2 = an error before or instead of a result (bad
argument, no bus named, unreadable log or DBC, bus that cannot be opened),
3 = the live bus failed during the run (the report of what was seen is
printed first), 130 = interrupted before a result. SIGINT, SIGTERM and SIGHUP
end a live run normally: the report is printed and the exit code is 0 or 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

from loader_rt.bus import add_bus_arguments, bus_config_from_args
from loader_rt.cli import SUMMARIES
from loader_rt.cli.common import (
    MAX_DURATION_S,
    duration_arg,
    non_negative_float,
    positive_float,
    require_named_bus,
    tell_the_truth_about_bus_help,
)
from loader_rt.config import BusConfig
from loader_rt.errors import BusError, ConfigError, LogFormatError
from loader_rt.monitor.analyzer import GATES, Analyzer, MonitorSettings
from loader_rt.monitor.sources import LiveSource, LogSource
from loader_rt.monitor.view import plain_line, render, render_text
from loader_rt.runtime.metrics import add_metrics_arguments, metrics_options

_ANALYZER_LOCK = threading.Lock()
"""Held while the live loop feeds the analyzer and while a metrics scrape reads it."""

EXIT_OK, EXIT_GATED, EXIT_ERROR, EXIT_BUS_LOST, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

MIN_INTERVAL_S = 0.1
"""Shortest ``--interval``: a report is ~1-10 kB and ~1 ms to build, so at most ten a
second (of log time: a 1-hour log gives at most 36,000 lines)."""
MAX_REFRESH_HZ = 30.0
"""Fastest live-view redraw (``--refresh``)."""

EPILOG = """\
verdicts (README, "Gating a test rig on the monitor"):
  lost      frames the E2E alive counter skipped (the evidence; JSON "lost")
  missed    lost + "missed_estimated": for messages without a counter, gaps of ~k cycles
            count k-1 (an estimate, labelled so)
  late      a frame more than --late-tolerance cycles after its expected time (one cycle
            after the previous frame, plus one per lost frame): a burst after a delay is
            one late frame, not loss
  stopped   no frame for more than --stop-cycles (+ tolerance) cycles: an event with the
            stop time (and the resume time); a log is judged to its end, a live bus to
            now; a run that sees no frame at all also fails --fail-on stopped
  absent    an expected DBC message (declared axes and mode) never seen
  e2e       frames the E2E Profile 1 receiver rejects (CRC, length, counter, repeated,
            out of sequence, conflict, range): the daemon's own checker
  errors    CAN error frames (counted on their own, like remote frames)
  truncated the log ends before its writer finished it (BLF cut or never closed, ASC
            without End TriggerBlock, a last line cut short, a .gz without its end):
            "truncated at ..."; every frame before the cut is analysed
expected period: --cycle NAME=MS, else the feel computer's declared frame period
(FeelConfig), else the DBC cycle time, else none (periods without a verdict).
--protocol odrive --profile NAME: ODrive CANSimple (names as in ODrive's DBC,
Axis<node>_<message>), no E2E; Set_Input_Pos expected every frame T, Heartbeat,
Get_Encoder_Estimates and Get_Torques at the profile's *_msg_rate_ms; a host that
sends Set_Axis_State(IDLE) ends its setpoints on purpose (not stopped).
--protocol cia402 --profile NAME: CiA 402 over CANopen, no E2E; SYNC, the host's
heartbeat and each RPDO1 every frame T, TPDO1/TPDO2 on every SYNC, the drive's heartbeat
at heartbeat_ms; EMCY, SDO and NMT without a period; each drive's NMT and 402 state and
EMCY codes are events; a host whose last RPDOs enabled no drive ends its streams on
purpose (not stopped).
--protocol moteus --profile NAME: moteus on CAN FD (29-bit ids), no E2E; each
controller's Moteus<id>_Position and Moteus<id>_Reply every frame T; classic frames
and frames that do not parse as register subframes rejected; each controller's mode
and fault code are events; a host whose last command to every controller was a stop
ends its streams on purpose (not stopped).
channels are analysed separately (bus load per channel); -c selects one of a log.
exit codes: 0 ok, 1 a --fail-on condition occurred, 2 error, 3 bus lost during the run,
130 interrupted before a result. SIGINT/SIGTERM/SIGHUP end a live run with its report.
"""


DRIVE_PROTOCOLS = ("odrive", "moteus", "cia402")
"""The drive protocols the monitor judges from a profile."""


def register(subparsers: Any) -> None:
    """Add the ``monitor`` subcommand."""
    parser = subparsers.add_parser(
        "monitor",
        help=SUMMARIES["monitor"],
        description="Frame-timing monitor of the control-loading bus (live or from a log).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("log", nargs="?", metavar="LOG",
                        help="log file to analyse (.blf .asc .log .csv .trc ..., also .gz; "
                             "- = standard input); without it, monitor the live bus -i/-c")
    parser.add_argument("--dbc", metavar="FILE", help="DBC file (default: the packaged DBC)")
    parser.add_argument("--protocol", choices=("dbc", *DRIVE_PROTOCOLS), default="dbc",
                        help="the traffic to judge: the project DBC (default), ODrive "
                             "CANSimple, moteus on CAN FD or CiA 402 over CANopen (each needs "
                             "--profile/--config: its drives, their rates, the frame period T)")
    parser.add_argument("--profile", metavar="NAME",
                        help="with --protocol odrive/moteus/cia402: built-in profile, e.g. "
                             "dms-pitch-odrive, dms-pitch-moteus, dms-pitch-cia402")
    parser.add_argument("--config", metavar="FILE",
                        help="with --protocol odrive/moteus/cia402: profile TOML file")
    parser.add_argument("--late-tolerance", type=non_negative_float("--late-tolerance", max_value=10.0),
                        default=0.5, metavar="F",
                        help="a frame more than F cycles after its expected time is late "
                             "(default 0.5)")
    parser.add_argument("--stop-cycles", type=positive_float("--stop-cycles", min_value=1.0,
                                                               max_value=1000.0), default=3.0,
                        metavar="K", help="a message silent for more than K cycles "
                                          "(+ tolerance) is stopped (default 3)")
    parser.add_argument("--cycle", action="append", default=[], metavar="NAME=MS",
                        help="expected period of a DBC message in ms (repeatable), e.g. "
                             "ForceCmd_Pitch=31.25; overrides FeelConfig and the DBC")
    parser.add_argument("--ignore-declared", action="store_true",
                        help="judge against the DBC cycle times even if the feel computer "
                             "declares its frame period (FeelConfig)")
    parser.add_argument("--id", metavar="LIST", default="",
                        help="analyse only these ids: comma list of hex ids (0x120,121); "
                             "an x suffix marks an extended id (18FF00FEx)")
    parser.add_argument("--filter", nargs="+", default=[], metavar="ID:MASK",
                        help="python-can filters: <can_id>:<can_mask> keeps ids with "
                             "id & mask == can_id & mask, <can_id>~<can_mask> the others "
                             "(hex); a frame kept by any filter is analysed")
    parser.add_argument("--duration", type=duration_arg(), metavar="S",
                        help="live: stop after S seconds (default: until Ctrl-C/SIGTERM)")
    parser.add_argument("--silence-warning", type=positive_float("--silence-warning", max_value=86400.0),
                        default=3.0, metavar="S",
                        help="live: warn on stderr when no frame came for S s (default 3)")
    parser.add_argument("--once", action="store_true",
                        help="no live view: print only the final summary")
    parser.add_argument("--interval", type=positive_float("--interval", min_value=MIN_INTERVAL_S,
                                                       max_value=MAX_DURATION_S), metavar="S",
                        help="print a (cumulative) status line / JSON line every S seconds "
                             "(log: of log time)")
    parser.add_argument("--json", action="store_true",
                        help="print JSON: one object at the end, or one line per --interval")
    parser.add_argument("--fail-on", metavar="LIST", default="",
                        help=f"exit 1 if any of these occurred: comma list of {', '.join(GATES)}")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="write period/latency time series and histograms "
                             "(needs pip install 'loader-rt[plots]')")
    parser.add_argument("--refresh", type=positive_float("--refresh", max_value=MAX_REFRESH_HZ,
                                                      why="a terminal redraw costs ~ms"), default=4.0,
                        metavar="HZ", help="live view refresh rate (default 4 Hz)")
    add_bus_arguments(parser)
    add_metrics_arguments(parser)
    tell_the_truth_about_bus_help(
        parser, without="reads LOG, and without LOG refuses to start",
        channel="live: the bus channel (socketcan can0, remote ws://127.0.0.1:54701/ ...); "
                "with a LOG: analyse only this channel of the log (as the report names it)")
    parser.set_defaults(func=run)


def parse_gates(text: str) -> list[str]:
    """``"late,e2e"`` -> ``["late", "e2e"]``; ``ConfigError`` naming an unknown one."""
    gates = [g.strip() for g in text.split(",") if g.strip()]
    unknown = [g for g in gates if g not in GATES]
    if unknown:
        raise ConfigError(f"--fail-on: unknown condition {unknown[0]!r} "
                          f"(choose from {', '.join(GATES)})")
    return gates


def parse_cycles(items: list[str]) -> tuple[tuple[str, float], ...]:
    """``["ForceCmd_Pitch=31.25"]`` -> ``(("ForceCmd_Pitch", 0.03125),)``."""
    out = []
    for item in items:
        name, sep, ms = item.partition("=")
        try:
            value = float(ms)
        except ValueError:
            value = float("nan")
        if not sep or not name.strip() or not value > 0 or value == float("inf"):
            raise ConfigError(f"--cycle: expected NAME=MS with a positive period, got {item!r}")
        out.append((name.strip(), value * 1e-3))
    return tuple(out)


def _hex(text: str, what: str) -> int:
    try:
        value = int(text, 16)
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not a hex number") from None
    if not 0 <= value < 1 << 29:
        raise ConfigError(f"{what}: {text!r} is outside 0..1FFFFFFF")
    return value


def parse_id_filter(ids: str, filters: list[str]) -> Callable[[int, bool], bool] | None:
    """A ``keep(arbitration_id, extended)`` predicate from ``--id`` and ``--filter``.

    ``--id`` entries are hex with an optional ``0x``; an ``x`` suffix marks an
    extended id (a standard and an extended id with the same number are
    different frames). ``--filter`` follows python-can (``can.logger``): hex
    ``can_id:can_mask`` matches ``id & mask == can_id & mask`` and
    ``can_id~can_mask`` the opposite. A frame passes if ``--id`` lists it or any
    filter matches; None if neither option is given.
    """
    wanted: set[tuple[int, bool]] = set()
    for raw in (t.strip() for t in ids.split(",") if t.strip()):
        text = raw.lower()
        ext = text.endswith("x")
        body = text[:-1] if ext else text
        value = _hex(body[2:] if body.startswith("0x") else body, "--id")
        if not ext and value > 0x7FF:
            raise ConfigError(f"--id: {raw!r} is over 0x7FF; mark an extended id with x "
                              f"({raw}x)")
        wanted.add((value, ext))
    rules: list[tuple[int, int, bool]] = []
    for item in filters:
        sep = ":" if ":" in item else "~" if "~" in item else None
        if sep is None:
            raise ConfigError(f"--filter: expected <can_id>:<can_mask> or "
                              f"<can_id>~<can_mask>, got {item!r}")
        can_id, mask = item.split(sep, 1)
        rules.append((_hex(can_id, "--filter"), _hex(mask, "--filter"), sep == "~"))
    if not wanted and not rules:
        return None

    def keep(arbitration_id: int, extended: bool) -> bool:
        if (arbitration_id, extended) in wanted:
            return True
        return any(((arbitration_id & mask) == (can_id & mask)) != invert
                   for can_id, mask, invert in rules)

    return keep


def _contract(args: argparse.Namespace) -> Any:
    """The message set to judge: the DBC's (``--dbc``) or an ODrive profile's."""
    if args.protocol in DRIVE_PROTOCOLS:
        return _drive_contract(args)
    if args.profile or args.config:
        raise ConfigError("--profile/--config name a drive profile: give them with "
                          "--protocol odrive, moteus or cia402")
    return _dbc_contract(args.dbc)


def _drive_contract(args: argparse.Namespace) -> Any:
    from loader_rt.cia402.config import cia402_config
    from loader_rt.cia402.contract import Cia402Contract
    from loader_rt.config import load_config, load_profile
    from loader_rt.moteus.config import moteus_config
    from loader_rt.moteus.contract import MoteusContract
    from loader_rt.odrive.config import odrive_config
    from loader_rt.odrive.contract import OdriveContract

    if args.dbc:
        raise ConfigError(f"--dbc judges the project DBC: --protocol {args.protocol} takes "
                          "its messages from the profile (--profile/--config)")
    if bool(args.profile) == bool(args.config):
        raise ConfigError(f"--protocol {args.protocol} needs one of --profile NAME or "
                          "--config FILE (the drives' node ids and rates)")
    profile = load_config(args.config) if args.config else load_profile(args.profile)
    if args.protocol == "odrive":  # (each refuses a profile of another protocol)
        return OdriveContract(odrive_config(profile), profile.period_s)
    if args.protocol == "moteus":
        return MoteusContract(moteus_config(profile), profile.period_s)
    return Cia402Contract(cia402_config(profile), profile.period_s)


def _dbc_contract(dbc: str | None) -> Any:
    from loader_rt.codec import Contract

    if dbc is None:
        return Contract()
    path = Path(dbc)
    if not path.is_file():
        raise ConfigError(f"--dbc: cannot read DBC {dbc!r}: no such file")
    try:
        return Contract(dbc_path=path)
    except Exception as err:  # cantools raises parser-specific errors
        raise ConfigError(f"--dbc: cannot load DBC {dbc!r}: {err}") from err


def run(args: argparse.Namespace, *, stdout: TextIO | None = None) -> int:
    """Run the monitor; returns the exit code (see the module docstring)."""
    out = stdout or sys.stdout
    gates = parse_gates(args.fail_on)
    if args.plot:
        from loader_rt.monitor.plot import _pyplot

        _pyplot()  # fail before monitoring for an hour, not after
    if not args.log:
        require_named_bus(args, "monitor")
    bus = bus_config_from_args(args, BusConfig())
    settings = _settings(args, bus)
    keep = parse_id_filter(args.id, args.filter)
    analyzer = Analyzer(_contract(args), settings, keep=keep)
    tty = bool(getattr(out, "isatty", lambda: False)())
    lost = _observe(args, analyzer, bus, out, tty=tty)
    _print_result(args, analyzer, out, tty=tty)
    return _exit_code(analyzer, gates, lost)


def _settings(args: argparse.Namespace, bus: BusConfig) -> MonitorSettings:
    """The analyzer's settings from the command line (and the bus's bit rate)."""
    data_bitrate = getattr(args, "data_bitrate", None)
    return MonitorSettings(bitrate=bus.bitrate, late_tolerance=args.late_tolerance,
                           stop_cycles=args.stop_cycles,
                           cycle_overrides=parse_cycles(args.cycle),
                           use_declared=not args.ignore_declared,
                           data_bitrate=int(data_bitrate) if data_bitrate else None)


def _observe(args: argparse.Namespace, analyzer: Analyzer, bus: BusConfig, out: TextIO, *,
             tty: bool) -> BusError | None:
    """Analyse the log, or the live bus (serving ``--metrics`` while it runs); returns
    the error if the live bus failed during the run."""
    metrics = metrics_options(args, "monitor")
    if args.log:
        if metrics:
            raise ConfigError("--metrics serves a live monitor: give -i/-c, not a log")
        channel = getattr(args, "channel", None)
        _run_log(args, analyzer, out, None if channel is None else str(channel))
        return None
    server = None
    if metrics:  # verdicts on /metrics, read under the lock the live loop feeds under
        from loader_rt.monitor.metrics import MonitorCollector
        from loader_rt.runtime.metrics import serve_metrics

        name = metrics["metrics_name"]
        server = serve_metrics(metrics["metrics"],
                               [MonitorCollector(analyzer, name, _ANALYZER_LOCK)],
                               name=name, cache_s=metrics["metrics_cache_s"])
        print(f"loader-rt monitor: metrics on {server.url}", file=sys.stderr, flush=True)
    try:
        return _LiveRun(args, analyzer, bus, out,
                        live_view=tty and not args.json and not args.once).run()
    finally:
        if server is not None:
            server.close()


def _print_result(args: argparse.Namespace, analyzer: Analyzer, out: TextIO, *,
                  tty: bool) -> None:
    """The final report (JSON, a rich table on a terminal, plain text in a pipe), and
    the ``--plot`` file."""
    if args.json:
        if not args.interval:
            print(json.dumps(analyzer.report()), file=out)
    elif tty:
        from rich.console import Console

        Console(file=out).print(render(analyzer))
    else:
        out.write(render_text(analyzer))
    if args.plot:
        from loader_rt.monitor.plot import write_plot

        write_plot(analyzer, args.plot)


def _exit_code(analyzer: Analyzer, gates: list[str], lost: BusError | None) -> int:
    """3 if the bus failed during the run, 1 if a gated condition occurred, else 0."""
    if lost is not None:
        print(f"loader-rt monitor: error: {lost}", file=sys.stderr)
        return EXIT_BUS_LOST
    occurred = analyzer.gated(gates)
    if occurred:
        print(f"loader-rt monitor: gated condition occurred: {', '.join(occurred)}",
              file=sys.stderr)
        return EXIT_GATED
    return EXIT_OK


def _emit(args: argparse.Namespace, analyzer: Analyzer, out: TextIO, index: int, *,
          final: bool = False) -> None:
    """One ``--interval`` line (cumulative); the last one of a run is marked ``final``
    (JSON ``"final": true``, plain lines start with ``final``) and printed once."""
    if args.json:
        report = analyzer.report()
        report["interval"] = index
        report["final"] = final
        print(json.dumps(report), file=out, flush=True)
    else:
        print(("final " if final else "") + plain_line(analyzer), file=out, flush=True)


def _run_log(args: argparse.Namespace, analyzer: Analyzer, out: TextIO,
             channel: str | None) -> None:
    # python-can's readers warn on stderr about a line they cannot parse (a cut TRC
    # line): the report says where the log is truncated, in one verdict
    logging.getLogger("can.io").addHandler(logging.NullHandler())
    interval = args.interval
    next_at: float | None = None
    index = 0
    n = 0
    channels: set[str] = set()
    source = LogSource(args.log)
    for frame in source:
        n += 1
        if channel is not None and frame.channel != channel:
            channels.add(frame.channel)
            continue
        if interval:
            if next_at is None:
                next_at = frame.timestamp_s + interval
            while frame.timestamp_s > next_at:  # intervals (start, start + S]: a frame
                _emit(args, analyzer, out, index)  # on the boundary closes its interval
                index += 1
                next_at += interval
        analyzer.feed_frame(frame)
    if source.cut is not None:
        analyzer.mark_truncated(source.cut.reason, source.cut.at_byte)
    if not n and source.cut is None:
        raise LogFormatError(f"log {args.log!r} holds no CAN frames")
    if channel is not None and not analyzer.frames:
        names = ", ".join(repr(c) for c in sorted(channels))
        raise ConfigError(f"-c {channel}: the log has no frames on that channel "
                          f"(its channels: {names})")
    analyzer.finish()
    if interval:
        _emit(args, analyzer, out, index, final=True)


@contextlib.contextmanager
def _stop_on_signals(source: LiveSource) -> Iterator[None]:
    """SIGTERM and SIGHUP end the live run like Ctrl-C: the report is still printed."""

    def stop(signum: int, _frame: object) -> None:
        source.stop_requested = True

    wanted = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP]
    previous = {}
    try:
        for sig in wanted:
            previous[sig] = signal.signal(sig, stop)
    except ValueError:  # not the main thread: no handlers, Ctrl-C still raises
        previous.clear()
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _LiveRun:
    """One live run: feeds the analyzer under :data:`_ANALYZER_LOCK` (a metrics scrape
    reads under it), judges the timeouts every 0.1 s and when idle, warns once per
    silence on stderr, and redraws the live view or prints the ``--interval`` lines."""

    def __init__(self, args: argparse.Namespace, analyzer: Analyzer, bus: BusConfig,
                 out: TextIO, *, live_view: bool) -> None:
        self.args, self.analyzer, self.bus, self.out = args, analyzer, bus, out
        self.live_view = live_view
        self.interval = args.interval
        self.source = LiveSource(bus)
        self.warned = False
        self.index = 0
        self.next_emit = time.monotonic() + self.interval if self.interval else None
        # a boundary within half an interval of the end is left to the final line
        self.end_at = None if args.duration is None else time.monotonic() + args.duration
        self.next_check = 0.0

    def run(self) -> BusError | None:
        """Monitor the live bus; returns the error if the bus failed during the run."""
        try:
            with _stop_on_signals(self.source):
                lost = self._loop()
                if lost is not None:
                    self._finish()
                    return lost
        finally:
            self.source.close()
        self._finish()
        return None

    def _loop(self) -> BusError | None:
        frames = self.source.frames(duration_s=self.args.duration)
        try:
            if self.live_view:
                self._view(frames)
            else:
                self._lines(frames)
        except KeyboardInterrupt:
            pass  # Ctrl-C outside the handler's reach: report what was seen
        except BusError as err:
            return err
        return None

    def _view(self, frames: Iterator[Any]) -> None:
        """The live table, redrawn at most ``--refresh`` times a second."""
        from rich.console import Console
        from rich.live import Live

        period = 1.0 / self.args.refresh
        next_draw = time.monotonic() + period
        with Live(render(self.analyzer), console=Console(file=self.out),
                  auto_refresh=False, transient=True) as live:
            for frame in frames:
                self._on_frame(frame)
                now = time.monotonic()
                if now >= next_draw:
                    live.update(render(self.analyzer), refresh=True)
                    next_draw = now + period

    def _lines(self, frames: Iterator[Any]) -> None:
        """No live view: an ``--interval`` line each interval (if asked)."""
        interval = self.interval
        for frame in frames:
            self._on_frame(frame)
            local = time.monotonic()
            if self.next_emit is not None and local >= self.next_emit:
                if self.end_at is None or local < self.end_at - interval / 2:
                    _emit(self.args, self.analyzer, self.out, self.index)  # (else: the final)
                    self.index += 1
                self.next_emit += interval

    def _on_frame(self, frame: Any) -> None:
        """Feed a frame (None: the source is idle); every 0.1 s also judge the timeouts
        (a message can stop while others keep the bus busy)."""
        if frame is None:
            self._on_idle()
            return
        with _ANALYZER_LOCK:
            self.analyzer.feed_frame(frame)
        local = time.monotonic()
        if local >= self.next_check:
            self.next_check = local + 0.1
            self._check_timeouts()

    def _on_idle(self) -> None:
        self._check_timeouts()
        silent = self.source.silent_for_s()
        if silent >= self.args.silence_warning and not self.warned:
            self.warned = True
            print(f"loader-rt monitor: warning: no CAN frame for {silent:.1f} s on "
                  f"interface {self.bus.interface!r} channel {self.bus.channel!r}",
                  file=sys.stderr, flush=True)
        elif silent < self.args.silence_warning:
            self.warned = False

    def _check_timeouts(self) -> None:
        now = self.source.now_bus_s()
        if now is not None:
            with _ANALYZER_LOCK:
                self.analyzer.check_timeouts(now)

    def _finish(self) -> None:
        _finish_live(self.analyzer, self.source)
        if self.interval and not self.live_view:
            _emit(self.args, self.analyzer, self.out, self.index, final=True)


def _finish_live(analyzer: Analyzer, source: LiveSource) -> None:
    """Judge the live run up to now (timeouts of messages silent at the end)."""
    now = source.now_bus_s()
    analyzer.finish(now)
