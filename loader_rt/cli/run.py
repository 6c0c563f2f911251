"""``loader-rt run``: the feel-computer daemon (``--sim`` for the built-in simulation)."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path
from typing import Any

from loader_rt.bus import add_bus_arguments, bus_config_from_args, check_log_path
from loader_rt.cli.common import non_negative_float, positive_float
from loader_rt.config import Profile, load_config, load_profile
from loader_rt.errors import ConfigError
from loader_rt.messages import CommandMode
from loader_rt.runtime import rt
from loader_rt.runtime.daemon import RunOptions, run


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run the feel computer (the daemon); --sim for the built-in closed-loop simulation",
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
    p.add_argument("--duration", type=positive_float("--duration"), default=None,
                   help="run length in seconds (default: 3 s with --sim, until a signal otherwise)")
    p.add_argument("--input", default=None,
                   help="pilot force with --sim: step:20, step:20@async, step:20@0.012, "
                        "sine:10@1.0, chirp:10@0.1-5:20, csv:FILE (default step:20)")
    p.add_argument("--mode", choices=("legacy", "gradient"), default=None,
                   help="command mode (overrides the profile)")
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
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end")
    p.add_argument("--switch-mode-at", type=positive_float("--switch-mode-at"), default=None,
                   help="switch legacy<->gradient at this time (s), bumplessly")
    p.add_argument("--rearm-after", type=non_negative_float("--rearm-after"), default=1.0,
                   help="re-arm a latched loader after its state is healthy this long "
                        "(s; SIGUSR1 re-arms at once)")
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
    p.set_defaults(func=main)


def build_profile(args: argparse.Namespace) -> Profile:
    """The profile with the command-line overrides applied (validated)."""
    profile = load_config(args.config) if args.config else load_profile(args.profile or "dms-pitch")
    top: dict[str, Any] = {}
    if args.mode:
        top["mode"] = CommandMode[args.mode.upper()]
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


def options_from(args: argparse.Namespace, profile: Profile | None = None) -> RunOptions:
    """The run options from the command line, every value checked (``ConfigError``).

    ``profile`` (default: :func:`build_profile`) gives the frame period that
    bounds ``--spin-us``.
    """
    if profile is None:
        profile = build_profile(args)
    if args.clock is not None and not args.sim and args.clock == "simulated":
        raise ConfigError("--clock simulated needs --sim (a real loader runs in real time)")
    if args.input is not None and not args.sim:
        raise ConfigError("--input drives the virtual loader's pilot: it needs --sim")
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
        rearm_after_s=args.rearm_after if args.rearm_after > 0 else None,
        switch_mode_at_s=args.switch_mode_at,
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
    how = ("identified from the frame-rate response (sampled loop)"
           if summary["mode"] == "legacy" else "fitted to the loader-rate response")
    lines.append("  (overshoot: peak position / static position at frame instants; "
                 f"omega_n [rad/s] and zeta {how})")
    for text in summary["warnings"]:
        lines.append(f"  warning: {text}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    profile = build_profile(args)
    options = options_from(args)
    summary = asyncio.run(run(profile, options))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(render(summary))
    return 0
