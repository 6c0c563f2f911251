"""``loader-rt run``: the feel-computer daemon (``--sim`` for the built-in simulation)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loader_rt.bus import add_bus_arguments, bus_config_from_args, check_log_path
from loader_rt.cli import SUMMARIES
from loader_rt.cli.common import (
    duration_arg,
    non_negative_float,
    positive_float,
    require_named_bus,
    tell_the_truth_about_bus_help,
)
from loader_rt.config import RANGES, Profile, load_config, load_profile
from loader_rt.errors import ConfigError
from loader_rt.flight.config import FlightConfig, flight_config_from_dict
from loader_rt.messages import CommandMode
from loader_rt.runtime import rt
from loader_rt.runtime.metrics import add_metrics_arguments, metrics_options

if TYPE_CHECKING:  # the daemon (asyncio, the bus, the codec ...) is imported when a run starts
    from loader_rt.runtime.daemon import RunOptions


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help=SUMMARIES["run"],
        description=(
            "Run the digital feel computer at a fixed frame period T over CAN. With --sim the "
            "virtual loader runs in this process; --clock simulated runs it faster than real "
            "time, deterministically."
        ),
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--profile", default=None, help="built-in profile (default: dms-pitch)")
    src.add_argument("--config", type=Path, default=None, help="TOML configuration file")
    p.add_argument("--sim", action="store_true", help="run the virtual loader in-process")
    p.add_argument("--clock", choices=("real", "simulated"), default=None,
                   help="simulated: lockstep, as fast as the CPU allows (default with --sim)")
    p.add_argument("--duration", type=duration_arg(), default=None,
                   help="run length in seconds (default: 3 s with --sim, until a signal otherwise)")
    p.add_argument("--input", default=None,
                   help="pilot force with --sim: step:20, step:20@async, step:20@0.012, "
                        "sine:10@1.0, chirp:10@0.1-5:20, csv:FILE (default step:20)")
    p.add_argument("--mode", choices=("legacy", "gradient", "compensated"), default=None,
                   help="command mode (overrides the profile): legacy force commands, gradient "
                        "commands, or force commands with the compensated law")
    p.add_argument("--period", type=positive_float("--period"), default=None,
                   help="frame period T in seconds")
    p.add_argument("--damping", type=non_negative_float("--damping"), default=None,
                   help="hardware damping b of every axis, N s/m")
    p.add_argument("--zeta", type=positive_float("--zeta"), default=None,
                   help="target damping ratio for gradient mode")
    p.add_argument("--allow-unstable", action="store_true",
                   help="run a legacy configuration the analysis predicts unstable")
    p.add_argument("--log", type=Path, default=None,
                   help="record every frame (.blf, .asc, .log, .csv, .trc, or .asc.gz ...: by "
                        "suffix; flushed every 50 ms; an existing file is refused)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    p.add_argument("--log-failure", choices=("continue", "stop"), default="continue",
                   help="when the log cannot be written (disk full): keep controlling without "
                        "it (default; a loud warning, an event, exit 6 at the end) or fade out "
                        "and exit 4")
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end")
    p.add_argument("--switch-mode-at", type=duration_arg("--switch-mode-at"), default=None,
                   help="switch legacy<->gradient at this time (s), bumplessly")
    fl = p.add_argument_group("flight model (the profile's [flight] table, or these)")
    fl.add_argument("--aircraft", default=None,
                    help="JSBSim aircraft flown in-process, e.g. T38, f16, c172x (trimmed at start)")
    fl.add_argument("--altitude-ft", type=positive_float("--altitude-ft"), default=None,
                    help="initial altitude of the trimmed condition, ft")
    fl.add_argument("--airspeed-kts", type=positive_float("--airspeed-kts"), default=None,
                    help="initial calibrated airspeed of the trimmed condition, kt")
    fl.add_argument("--flight", default=None, metavar="SPEC",
                    help="embedded (JSBSim in-process); fg:HOST:FDM_PORT:CTRLS_PORT "
                         "(FlightGear: native FDM v24/v25 in, generic-protocol controls out, "
                         "only the owned flight controls; see the README); or "
                         "xplane:HOST:PORT (X-Plane 11/12 UDP: RREF in, DREF out). HOST: "
                         "IPv4, IPv6 ([::1]) or a host name")
    fl.add_argument("--bob-weight", choices=("total", "manoeuvre"), default=None,
                    help="bob weight from the model's total n_z (Fig. 7(a)) or its manoeuvre "
                         "part with the 1-g/trim part as a trim force (Fig. 7(b))")
    fl.add_argument("--no-flight", action="store_true",
                    help="ignore the profile's [flight] table (the static feel)")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="with --sim: time histories of stick position, loader force and n_z")
    p.add_argument("--rearm-after", type=non_negative_float(
                       "--rearm-after", max_value=RANGES["supervision.recover_hold_s"].hi), default=None,
                   help="automatic recovery (re-arm a latched loader, re-engage a passive one) "
                        "after its state is healthy this long, s (default: the profile's, 1 s); "
                        "SIGUSR1 is the operator re-arm")
    p.add_argument("--rearm-attempts", type=int, default=None,
                   help="automatic recovery attempts before an operator re-arm is needed "
                        "(default: the profile's, 3; 0: operator only). A loader found latched "
                        "at start-up always waits for the operator unless the profile sets "
                        "supervision.rearm_at_startup")
    add_metrics_arguments(p)
    rtg = p.add_argument_group("real-time options (the systemd unit sets these)")
    rtg.add_argument("--ticker", choices=("auto", "timerfd", "sleep"), default="auto",
                     help="frame timer: timerfd (Linux) or asyncio sleep (portable)")
    rtg.add_argument("--spin-us", type=non_negative_float("--spin-us"), default=0.0,
                     help="busy-wait this long before each deadline (at most half the frame "
                          "period; not with --fifo)")
    rtg.add_argument("--fifo", type=int, default=None, metavar="PRIO",
                     help="SCHED_FIFO priority (1-99)")
    rtg.add_argument("--cpus", default=None, help="CPU affinity, e.g. 1 or 2,3")
    rtg.add_argument("--mlock", action="store_true", help="mlockall(MCL_CURRENT|MCL_FUTURE)")
    rtg.add_argument("--timer-slack-ns", type=int, default=None,
                     help="prctl timer slack, 1..1e9 ns")
    rtg.add_argument("--freeze-gc", action="store_true",
                     help="gc.freeze() after start-up; collect only between frames")
    add_bus_arguments(p)
    tell_the_truth_about_bus_help(p, without="refuses to start unless --sim (or a --config "
                                  "whose [bus] names a real interface)")
    p.set_defaults(func=main)


def build_profile(args: argparse.Namespace) -> Profile:
    """The profile with the command-line overrides applied (validated)."""
    profile = load_config(args.config) if args.config else load_profile(args.profile or "dms-pitch")
    top: dict[str, Any] = {}
    if args.mode:
        top["compensated"] = args.mode == "compensated"
        top["mode"] = CommandMode.LEGACY if top["compensated"] else CommandMode[args.mode.upper()]
    if args.period:
        top["period_s"] = args.period
    if not args.sim:
        top["bus"] = bus_config_from_args(args, profile.bus)
    if top:
        profile = profile.replace(**top)
    axis: dict[str, Any] = {}
    if args.damping is not None:
        axis["hardware_damping_n_s_per_m"] = args.damping
    if args.zeta is not None:
        axis["zeta"] = args.zeta
    if axis:
        profile = profile.replace_axes(**axis)
    return profile


def flight_from(args: argparse.Namespace, profile: Profile) -> FlightConfig | None:
    """The flight model of the run: the profile's [flight] table with the flags on top,
    validated here (one-line errors naming the key) before anything engages."""
    flags = {"aircraft": args.aircraft, "altitude_ft": args.altitude_ft,
             "airspeed_kts": args.airspeed_kts, "link": args.flight,
             "bob_weight": args.bob_weight}
    given = {k: v for k, v in flags.items() if v is not None}
    if args.no_flight:
        if given:
            raise ConfigError("--no-flight with flight-model flags: choose one")
        return None
    table = dict(profile.flight)
    if not table and not given:
        return None
    table.update(given)
    where = f"{args.config}: " if args.config else ""
    try:
        return flight_config_from_dict(table)
    except ConfigError as err:
        raise ConfigError(f"{where}{err}") from None


def options_from(args: argparse.Namespace, profile: Profile | None = None) -> RunOptions:
    """The run options from the command line, every value checked (``ConfigError``).

    ``profile`` (default: :func:`build_profile`) gives the frame period that
    bounds ``--spin-us``.
    """
    from loader_rt.runtime.daemon import RunOptions

    if profile is None:
        profile = build_profile(args)
    if args.clock is not None and not args.sim and args.clock == "simulated":
        raise ConfigError("--clock simulated needs --sim (a real loader runs in real time)")
    if args.input is not None and not args.sim:
        raise ConfigError("--input drives the virtual loader's pilot: it needs --sim")
    if args.rearm_attempts is not None and not 0 <= args.rearm_attempts <= 100:
        raise ConfigError(f"--rearm-attempts must be 0..100, got {args.rearm_attempts}")
    if args.fifo is not None and args.spin_us:
        raise ConfigError("--spin-us with --fifo: RT throttling would stall the process; "
                          "use one or the other")
    cpus = None
    if args.cpus:
        try:
            cpus = tuple(int(c) for c in args.cpus.split(","))
        except ValueError:
            raise ConfigError(f"--cpus must be a comma-separated list of CPU numbers, "
                              f"got {args.cpus!r}") from None
    spin_s = rt.check_spin(args.spin_us * 1e-6, profile.period_s)
    if args.log is not None:
        check_log_path(args.log, force=getattr(args, "force", False))
    simulated = args.sim and (args.clock or "simulated") == "simulated"
    if args.plot is not None:
        from loader_rt.runtime.plot import check_plot

        check_plot(args.plot, sim=args.sim, duration_given=args.duration is not None)
    duration = args.duration if args.duration is not None else (3.0 if args.sim else None)
    return RunOptions(
        sim=args.sim,
        simulated_clock=simulated,
        duration_s=duration,
        pilot=args.input if args.input is not None else ("step:20" if args.sim else "none"),
        log_path=args.log,
        ticker=args.ticker,
        spin_s=spin_s,
        rt=rt.check(rt.RtOptions(
            fifo_priority=args.fifo,
            cpus=cpus,
            lock_memory=args.mlock,
            timer_slack_ns=args.timer_slack_ns,
            freeze_gc=args.freeze_gc,
        )),
        allow_unstable=args.allow_unstable,
        rearm_after_s=args.rearm_after,
        rearm_attempts=args.rearm_attempts,
        switch_mode_at_s=args.switch_mode_at,
        plot_path=args.plot,
        force_log=args.force,
        log_failure=args.log_failure,
        **metrics_options(args, profile.name),
    )


def _fmt(value: Any, spec: str) -> str:
    if value is None:
        return "-".rjust(int(spec.split(".")[0]))
    return format(value, spec)


def render(summary: dict[str, Any]) -> str:
    """The readable summary (without --json)."""
    w = summary["wake_latency_us"]
    lines = [
        f"loader-rt run: {summary['profile']}, {summary['mode']} mode, "
        f"T = {summary['period'] * 1e3:g} ms, {summary['clock']} clock, input {summary['input']}",
        f"  frames {summary['frames']}  overruns {summary['overruns']}  missed {summary['missed']}"
        f"  wake latency p50/p99/max {w['p50']:.0f}/{w['p99']:.0f}/{w['max']:.0f} us",
    ]
    if summary["rx_errors"]:
        lines.append(f"  rejected frames: {summary['rx_errors']}")
    header = f"  {'axis':<6}{'overshoot':>10}{'omega_n':>10}{'omega_c':>10}{'ratio':>8}{'zeta':>7}"
    lines.append(header)
    for name, a in summary["axes"].items():
        lines.append(
            f"  {name:<6}{_fmt(a.get('overshoot'), '10.3f')}{_fmt(a.get('omega_n'), '10.2f')}"
            f"{_fmt(a.get('omega_c'), '10.2f')}{_fmt(a.get('frequency_ratio'), '8.3f')}"
            f"{_fmt(a.get('zeta'), '7.3f')}"
        )
    how = {"legacy": "identified from the frame-rate response (sampled loop)",
           "compensated": "of the law on the plant the frame-rate response shows"
           }.get(summary["mode"], "fitted to the loader-rate response")
    lines.append("  (overshoot: peak position / static position at frame instants; "
                 f"omega_n [rad/s] and zeta {how})")
    for name, a in summary["axes"].items():
        # (the fit takes the samples at the frame instants: on a real clock the state's
        # age shows in the fitted mass, so the plant is printed on the simulated clock)
        if a.get("fitted_mass_kg") is not None and summary["clock"] == "simulated":
            lines.append(
                f"  {name}: the response shows m = {a['fitted_mass_kg']:.4g} kg, "
                f"b = {a['fitted_damping_n_s_per_m']:.4g} N s/m (the design's "
                f"{a['design_mass_kg']:.4g} kg, {a['design_damping_n_s_per_m']:.4g} N s/m); "
                f"the designed pair {a['design_omega_n']:.2f} rad/s, zeta {a['design_zeta']:.3f}")
    ac = summary.get("aircraft")
    if ac:
        per_g = ac.get("stick_force_per_g_n")
        lines.append(
            f"  aircraft {ac['model']} ({ac['link']}) at {ac['condition']['altitude_ft']:g} ft, "
            f"{ac['condition']['airspeed_kts']:g} kt: n_z peak {ac.get('n_z_peak_g', '-')} g, "
            f"steady {ac.get('n_z_steady_g', '-')} g, stick force per g "
            f"{'-' if per_g is None else format(per_g, '.1f')} N/g, flight model "
            f"p50 {ac['frame_cost_us']['p50']:.0f} us per frame")
    for text in summary["warnings"]:
        lines.append(f"  warning: {text}")
    outcome = str(summary.get("outcome", "completed"))
    log = summary.get("log") or {}
    lines.append(f"  outcome {outcome.replace('_', ' ')}"
                 + (" (the log failed: the record is incomplete)" if log.get("failed") else "")
                 + (f", exit {summary['exit_code']}" if "exit_code" in summary else ""))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    import asyncio

    from loader_rt.runtime.daemon import Daemon

    profile = build_profile(args)
    options = dataclasses.replace(options_from(args, profile), flight=flight_from(args, profile))
    if options.simulated_clock and options.flight is not None and options.flight.link_spec:
        raise ConfigError(f"--flight {options.flight.link}: an external simulator runs in "
                          "real time: use --clock real")
    # a daemon on an in-process bus of its own would wait for a loader that cannot exist
    require_named_bus(args, "run", default_named=args.sim or (
        args.config is not None and profile.bus.interface != "virtual"))
    daemon = Daemon(profile, options)

    def report(summary: dict[str, Any]) -> None:  # runs with the stop signals still handled
        summary["exit_code"] = exit_code(summary)
        if options.plot_path is not None:
            from loader_rt.runtime.plot import plot_run

            plot_run(daemon, options.plot_path)
        print(json.dumps(summary, indent=2) if args.json else render(summary), flush=True)

    # after the summary a stop signal is ignored (the exit code is decided), never the
    # default action: the daemon swaps its handlers for this in one call each
    summary = asyncio.run(daemon.run(report, after_signals=signal.SIG_IGN))
    return exit_code(summary)


EXIT_CODES = {"completed": 0, "stopped": 0, "bus_lost": 3, "log_failed": 4,
              "never_engaged": 5}
"""``loader-rt run`` exit codes by outcome: 0 the run ended as asked (its duration, or a
stop signal, after the fade-out); 2 a bad configuration or argument (nothing engaged);
3 the CAN bus was lost (summary printed, log closed, the loader left to its watchdog);
4 the log could not be written and ``--log-failure stop`` faded the run out; 5 never
engaged (frames ran, but the loader never confirmed every axis running: no loader on
the bus, a latched loader waiting for the operator ...); 6 the run ended as asked but
the log failed (``--log-failure continue``: the record is incomplete); 130 interrupted
before the run started."""

EXIT_LOG_INCOMPLETE = 6


def exit_code(summary: dict[str, Any]) -> int:
    code = EXIT_CODES.get(str(summary.get("outcome", "completed")), 1)
    log = summary.get("log") or {}
    if code == 0 and log.get("failed"):
        return EXIT_LOG_INCOMPLETE
    return code
