"""``loader-rt plant``: the virtual loader on a CAN bus, in real time.

Runs :class:`~loader_rt.plant.node.VirtualLoader` (``--protocol dbc``, the project
DBC), the emulated moteus (``--protocol moteus``, CAN FD, one controller per
``[moteus.axes.*]``: :class:`~loader_rt.plant.moteus_node.EmulatedMoteus`), the
emulated ODrive (``--protocol odrive``,
:class:`~loader_rt.plant.odrive_node.EmulatedOdrive`: CANSimple, one drive per
``[odrive.axes.*]``) or the emulated CiA 402 drives (``--protocol cia402``,
:class:`~loader_rt.plant.cia402_node.EmulatedCia402`: CANopen, one drive per
``[cia402.axes.*]``; default: the profile's ``loader.protocol``) at the loader's sample
period on
absolute monotonic deadlines (the runtime's frame scheduler: timerfd on Linux,
asyncio sleep elsewhere) until ``--duration`` ends or a signal arrives, then
closes the bus.

Exit codes: 0 when the duration ends or on SIGINT, SIGTERM or SIGHUP (each a
clean stop: the summary line, the bus shut down); 2 for a bad argument or
configuration; 3 when the CAN transport goes away (interface down,
python-can-remote server stopped): one error line, no traceback. A frame the
bus refuses to send (full transmit queue) is dropped and counted, as the
hardware would lose it.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import signal
import sys
from pathlib import Path
from typing import Any

from loader_rt.bus import (
    Bus,
    ContainedBus,
    add_bus_arguments,
    bus_config_from_args,
    open_bus,
    shutdown_bus,
)
from loader_rt.cli import SUMMARIES, StartUpStop, ignore_stop_signals
from loader_rt.cli.common import (
    duration_arg,
    positive_float,
    require_named_bus,
    tell_the_truth_about_bus_help,
)
from loader_rt.config import RANGES, Profile, load_config, load_profile
from loader_rt.errors import BusClosedError, BusError, ConfigError
from loader_rt.messages import Axis
from loader_rt.plant.cia402_node import EmulatedCia402
from loader_rt.plant.drive_faults import DriveFault, parse_drive_fault
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.moteus_node import EmulatedMoteus
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.odrive_node import EmulatedOdrive
from loader_rt.plant.pilot import parse_input
from loader_rt.plant.sensor import ReportHook, parse_sensor_fault
from loader_rt.runtime import signals, timerfd
from loader_rt.runtime.clock import SleepTicker, Ticker
from loader_rt.runtime.metrics import (
    FramePace,
    LoopMetricsServer,
    add_metrics_arguments,
    metrics_options,
    serve_metrics_loop,
)
from loader_rt.runtime.scheduler import FrameScheduler


def register(sub: Any) -> None:
    p = sub.add_parser(
        "plant",
        help=SUMMARIES["plant"],
        description=(
            "Answer on the CAN bus exactly as the control-loader hardware would: one "
            "LoaderState frame per axis every loader sample, force/gradient commands "
            "honoured with the loader's timing, watchdog and safe state; or, with "
            "--protocol odrive, as one ODrive per axis speaking CANSimple (the drive's "
            "cascaded loop at its control rate, its watchdog, Heartbeat and estimates); or, "
            "with --protocol moteus, as one mjbots moteus per axis on CAN FD (position mode "
            "at its PWM rate, the per-command watchdog, the query reply); or, with "
            "--protocol cia402, as one CiA 402 servo drive per axis over CANopen (SDO "
            "server, SYNC-latched PDOs in cyclic synchronous torque, heartbeat producer and "
            "consumer, EMCY)."
        ),
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--profile", default=None, help="built-in profile (default: dms-pitch)")
    src.add_argument("--config", type=Path, default=None, help="TOML configuration file")
    p.add_argument("--axes", default=None,
                   help="comma-separated axes to load, e.g. pitch,roll,yaw (default: the "
                        "profile's)")
    p.add_argument("--input", action="append", default=None, metavar="[AXIS=]SPEC",
                   help="pilot force: none, step:20, step:20@0.012, sine:10@1.0, "
                        "chirp:10@0.1-5:20, csv:FILE; AXIS=SPEC for one axis (repeatable; "
                        "default none)")
    p.add_argument("--duration", type=duration_arg(), default=None,
                   help="run length in seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--ideal", action="store_true",
                   help="render gradient commands exactly (closed form) instead of at the "
                        "inner-loop rate")
    p.add_argument("--inner-rate", type=positive_float("--inner-rate"), default=None,
                   help="inner servo-loop rate in Hz (overrides the profile)")
    p.add_argument("--ticker", choices=("auto", "timerfd", "sleep"), default="auto",
                   help="sample timer: timerfd (Linux) or asyncio sleep (portable)")
    p.add_argument("--sensor-fault", default=None, metavar="KIND@SECONDS",
                   help="test rigs: from SECONDS after start the states report a failed "
                        "sensor: stuck-position (position frozen, velocity live), frozen "
                        "(every state repeated, the alive counter running) or dead-force "
                        "(force reads 0 while engaged); the stick itself moves on")
    p.add_argument("--drive-fault", default=None, metavar="KIND@SECONDS",
                   help="an emulated drive, test rigs: SECONDS after start it faults or "
                        "goes quiet. odrive: an axis error (DRV_FAULT, MOTOR_OVER_TEMP "
                        "...: it disarms), heartbeat-lost, estimates-lost; moteus: a fault "
                        "code (33 or motor-driver-fault ...: mode 1), replies-lost; "
                        "cia402: an EMCY code (0x2310 ...: FAULT), heartbeat-lost, tpdo-lost")
    p.add_argument("--protocol", choices=("dbc", "odrive", "moteus", "cia402"), default=None,
                   help="the loader's protocol: the project DBC, an emulated ODrive "
                        "(CANSimple, the profile's [odrive]), an emulated moteus (CAN FD, "
                        "the profile's [moteus]) or emulated CiA 402 drives (CANopen, the "
                        "profile's [cia402]); default: the profile's loader.protocol")
    add_metrics_arguments(p)
    add_bus_arguments(p)
    tell_the_truth_about_bus_help(p, without="refuses to start unless a --config names a real "
                                  "interface in its [bus]")
    p.set_defaults(func=main)


def build_profile(args: argparse.Namespace) -> Profile:
    """The profile with the command-line overrides applied (validated)."""
    profile = load_config(args.config) if args.config else load_profile(args.profile or "dms-pitch")
    loader = profile.loader
    if args.ideal:
        loader = dataclasses.replace(loader, ideal_continuous=True)
    if args.inner_rate is not None:
        RANGES["loader.inner_rate_hz"].check("--inner-rate (loader.inner_rate_hz)",
                                             args.inner_rate)
        loader = dataclasses.replace(loader, inner_rate_hz=args.inner_rate)
    try:
        return profile.replace(loader=loader, bus=bus_config_from_args(args, profile.bus))
    except ConfigError as err:
        if args.inner_rate is None or "inner_rate_hz" not in str(err):
            raise
        raise ConfigError(f"--inner-rate: {err}") from None


def parse_axes(text: str | None, profile: Profile) -> tuple[Axis, ...]:
    """Axes from ``--axes`` (each must be in the profile)."""
    if not text:
        return tuple(a.axis for a in profile.axes)
    try:
        axes = tuple(Axis.parse(part) for part in text.split(",") if part.strip())
    except ValueError as err:
        raise ConfigError(f"--axes: {err}") from None
    if not axes:
        raise ConfigError("--axes: name at least one axis (pitch, roll, yaw)")
    for ax in axes:
        profile.axis(ax)  # ConfigError if the profile lacks it
    return axes


def parse_inputs(specs: list[str] | None, axes: tuple[Axis, ...]) -> dict[Axis, PilotForce]:
    """Pilot inputs from ``--input`` values (``SPEC`` for every axis, ``AXIS=SPEC`` for one)."""
    out: dict[Axis, PilotForce] = {}
    for spec in specs or ():
        head, eq, tail = spec.partition("=")
        if eq and ":" not in head:
            try:
                ax = Axis.parse(head)
            except ValueError as err:
                raise ConfigError(f"--input {spec!r}: {err}") from None
            if ax not in axes:
                raise ConfigError(f"--input {spec!r}: axis {ax.label!r} is not loaded")
            out[ax] = parse_input(tail)
        else:
            pilot = parse_input(spec)
            for ax in axes:
                out[ax] = pilot
    return out


def _ticker(choice: str) -> Ticker:
    if choice == "timerfd" or (choice == "auto" and timerfd.available()):
        return timerfd.TimerfdTicker()
    return SleepTicker()


#: Exit code when the CAN transport goes away mid-run
EXIT_BUS_LOST = 3
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


async def _serve_metrics(metrics: dict[str, Any], profile: Profile,
                         live: dict[str, Any]) -> LoopMetricsServer | None:
    """The ``--metrics`` server over what ``live`` will hold (before the bus opens: a
    port in use is a one-line error before anything is opened)."""
    if not metrics:
        return None
    from loader_rt.runtime.exporter import PlantCollector  # prometheus-client: only here

    def stats() -> Any:
        scheduler = live.get("scheduler")
        return scheduler.stats if scheduler is not None else None

    def send_failures() -> int:
        bus = live.get("bus")
        return int(bus.send_failures) if bus is not None else 0

    collector = PlantCollector(metrics["metrics_name"], loader=lambda: live.get("loader"),
                               stats=stats, send_failures=send_failures,
                               bitrate_bps=profile.bus.bitrate)
    period_s = profile.loader.sample_period_s  # scrapes render right after samples
    server = await serve_metrics_loop(metrics["metrics"], [collector],
                                      pace=FramePace(stats, period_s),
                                      name=metrics["metrics_name"],
                                      cache_s=metrics["metrics_cache_s"])
    print(f"loader-rt plant: metrics on {server.url}", file=sys.stderr, flush=True)
    return server


_DRIVES = {
    "odrive": ("dms-pitch-odrive",
               "the drive's own loop renders the law; its word is CANSimple's"),
    "moteus": ("dms-pitch-moteus",
               "the drive's own loop renders the law; its word is the register protocol's"),
    "cia402": ("dms-pitch-cia402",
               "the drive renders a torque set-point; its word is CANopen's"),
}
"""The emulated drives: the profile to try, and why the DBC loader's options do not apply."""


def protocol_of(args: argparse.Namespace, profile: Profile) -> str:
    """``--protocol`` checked against what the emulated loader supports (one line)."""
    protocol: str = args.protocol or profile.loader.protocol
    if protocol not in _DRIVES and getattr(args, "drive_fault", None):
        raise ConfigError("--drive-fault needs an emulated drive (--protocol odrive, "
                          "moteus or cia402); the DBC loader's is --sensor-fault")
    if protocol not in _DRIVES:
        return protocol
    example, why = _DRIVES[protocol]
    if profile.loader.protocol != protocol:
        raise ConfigError(f"--protocol {protocol}: profile {profile.name!r} has no such drives "
                          f"([loader] protocol = \"{protocol}\" and [{protocol}.axes.*]; try "
                          f"--profile {example})")
    for flag, given in (("--ideal", args.ideal), ("--sensor-fault", args.sensor_fault),
                        ("--metrics", getattr(args, "metrics", None))):
        if given:
            raise ConfigError(f"{flag} is not supported with --protocol {protocol} ({why})")
    return protocol


async def _serve(profile: Profile, axes: tuple[Axis, ...], pilots: dict[Axis, PilotForce],
                 ticker: Ticker, duration_s: float | None,
                 metrics: dict[str, Any] | None = None,
                 report: ReportHook | None = None, protocol: str = "dbc",
                 drive_fault: DriveFault | None = None) -> None:
    stop = asyncio.Event()
    installed: signals.Handlers = {}
    lost = False
    raw: Bus | None = None
    live: dict[str, Any] = {}  # what the metrics read, once it exists
    server = await _serve_metrics(metrics or {}, profile, live)
    try:
        # Opening may block (a python-can-remote server that accepts but never
        # answers): the CLI's start-up handlers stay until it returns, so a signal here
        # ends start-up at once (StartUpStop) instead of waiting for an event loop turn.
        raw = open_bus(profile.bus)
        # from here on a signal is a clean stop of the loop
        installed = signals.take_over(dict.fromkeys(_STOP_SIGNALS, stop.set))
        bus = ContainedBus(raw, tolerate=True)
        loader: VirtualLoader | EmulatedOdrive | EmulatedMoteus | EmulatedCia402
        drives = ""
        hooks: dict[str, Any] = {} if drive_fault is None else {
            "silence": drive_fault.silence, "after_sample": drive_fault.after_sample}
        if protocol == "moteus":
            loader = EmulatedMoteus(profile, bus, pilot=pilots, axes=axes, **hooks)
            drives = " as emulated moteus controllers (id " + ", ".join(
                str(loader.controller(a).mo.id) for a in axes) + ", CAN FD)"
        elif protocol == "odrive":
            loader = EmulatedOdrive(profile, bus, pilot=pilots, axes=axes, **hooks)
            drives = " as emulated ODrives (node " + ", ".join(
                str(loader.drive(a).od.node_id) for a in axes) + ")"
        elif protocol == "cia402":
            loader = EmulatedCia402(profile, bus, pilot=pilots, axes=axes, **hooks)
            drives = " as emulated CiA 402 drives (node " + ", ".join(
                str(loader.drive(a).cfg.node_id) for a in axes) + ")"
        else:
            loader = VirtualLoader(profile, bus, pilot=pilots, axes=axes, report=report)
        if drive_fault is not None and not isinstance(loader, VirtualLoader):
            drive_fault.bind(loader, axes)
            drives += f", --drive-fault {drive_fault.kind} at {drive_fault.at_s:g} s"
        live.update(bus=bus, loader=loader)
        print(
            f"loader-rt plant: {profile.name}{drives}, axes {','.join(a.label for a in axes)}, "
            f"sample {loader.period_s * 1e3:g} ms, inner {1 / loader.inner_step_s:g} Hz"
            f"{' (ideal)' if profile.loader.ideal_continuous else ''}, on "
            f"{profile.bus.interface}:{profile.bus.channel}",
            file=sys.stderr, flush=True,
        )
        scheduler = FrameScheduler(loader.period_s, ticker)
        live["scheduler"] = scheduler
        max_frames = None if duration_s is None else max(1, round(duration_s / loader.period_s))
        try:
            await scheduler.run(lambda tick: loader.sample(tick.deadline_s), stop=stop,
                                max_frames=max_frames)
        except BusClosedError:
            lost = True
            raise
        finally:
            errors = sum(loader.rx_errors.values())
            print(
                f"loader-rt plant: stopped after {loader.samples} samples, "
                f"{loader.rx_commands} commands, {errors} rejected frames, "
                f"{scheduler.stats.overruns} overruns, {bus.send_failures} failed sends",
                file=sys.stderr, flush=True,
            )
    finally:
        if raw is not None:
            try:
                shutdown_bus(raw)
            except BusError as err:
                if not lost:  # a lost transport fails here too: its error line says it all
                    print(f"loader-rt plant: warning: {err}", file=sys.stderr, flush=True)
        # kept until the bus is closed and the summary printed; then a signal is ignored
        # (the exit code is decided; the CLI's main() restores the original handlers)
        signals.hand_over(installed, signal.SIG_IGN)
        if server is not None:
            await server.aclose()


def main(args: argparse.Namespace) -> int:
    try:
        profile = build_profile(args)
        require_named_bus(args, "plant", default_named=(
            getattr(args, "config", None) is not None and profile.bus.interface != "virtual"))
        axes = parse_axes(args.axes, profile)
        pilots = parse_inputs(args.input, axes)
        ticker = _ticker(args.ticker)
        metrics = metrics_options(args, profile.name)
        protocol = protocol_of(args, profile)
        report = parse_sensor_fault(args.sensor_fault) if args.sensor_fault else None
        drive_fault = parse_drive_fault(args.drive_fault, protocol) if args.drive_fault \
            else None
        if drive_fault is not None:
            drive_fault.check(profile, axes)
        asyncio.run(_serve(profile, axes, pilots, ticker, args.duration, metrics, report,
                           protocol, drive_fault))
    except StartUpStop as stopped:  # the CLI's start-up handlers: a clean stop, exit 0
        print(f"loader-rt plant: {stopped.args[0]} during start-up: stopped before the "
              "loader ran", file=sys.stderr, flush=True)
        return 0
    except BusClosedError as err:
        if args.debug:
            raise
        print(f"loader-rt plant: error: {err}", file=sys.stderr, flush=True)
        return EXIT_BUS_LOST
    finally:
        ignore_stop_signals()  # the result is decided (the CLI restores the handlers)
    return 0
