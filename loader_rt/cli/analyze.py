"""``loader-rt analyze``: the sampled-data analysis of the 1977 Langley study.

    loader-rt analyze step   --mass M --damping B --gradient K --period T [...]
    loader-rt analyze design --profile dms-pitch | --mass M --gradient K --period T [...]
    loader-rt analyze charts [--out DIR]

All values SI (``--us-units`` takes the paper's slug, lb/ft, lb s/ft, lb/rad, rad/ft).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from loader_rt.analysis import Loop, continuous_damping, paper, report
from loader_rt.analysis import compensated as _comp
from loader_rt.analysis import model as _model
from loader_rt.analysis.charts import (
    CHART_FIELDS,
    COMPENSATED_FIELD,
    compensated_family,
    legacy_family,
    table_one_markdown,
    table_one_rows,
    write_charts,
)
from loader_rt.cli import SUMMARIES
from loader_rt.cli.common import bounded_int, non_negative_float, positive_float
from loader_rt.config import RANGES, AxisConfig, Range, load_profile
from loader_rt.errors import ConfigError

# Per quantity: SI unit, US unit, factor US -> SI.
_US = {
    "mass": ("kg", "slug", paper.SLUG_KG),
    "damping": ("N s/m", "lb s/ft", paper.LB_S_PER_FT_N_S_PER_M),
    "software_damping": ("N s/m", "lb s/ft", paper.LB_S_PER_FT_N_S_PER_M),
    "gradient": ("N/m", "lb/ft", paper.LB_PER_FT_N_PER_M),
    "bob_weight": ("N/rad", "lb/rad", paper.LB_PER_RAD_N_PER_RAD),
    "gearing": ("rad/m", "rad/ft", paper.RAD_PER_FT_RAD_PER_M),
}


MAX_STEP_SAMPLES = report.MAX_STEP_SAMPLES
"""Most samples of a step response (``--samples`` and the automatic length)."""

MAX_CHART_POINTS = 2000
"""Most abscissa points per chart curve (``--points``; the paper's figures need ~100)."""


def register(subparsers: Any) -> None:
    """Add ``analyze`` and its ``step``, ``design`` and ``charts`` subcommands."""
    parser = subparsers.add_parser(
        "analyze",
        help=SUMMARIES["analyze"],
        description="Sampled-data analysis of the control-loading loop (brief sections 2-5).",
    )
    sub = parser.add_subparsers(dest="analysis", metavar="ANALYSIS")
    parser.set_defaults(func=lambda _args: (parser.print_help(), 2)[1])

    step = sub.add_parser("step", help="unit-step response of one sampled loop",
                          description="Unit step in stick force: overshoot, omega_n, zeta.")
    step.add_argument("--mass", type=positive_float("--mass"), required=True, help="m [kg]")
    step.add_argument("--damping", type=non_negative_float("--damping"), required=True,
                      help="hardware damping b [N s/m]")
    _loop_arguments(step, required=True)
    step.add_argument("--software-damping", type=non_negative_float("--software-damping"),
                      default=0.0, help="digital damping b1 [N s/m]")
    step.add_argument("--case", choices=("sync", "async"), default="sync",
                      help="sync: case I, step at a sample; async: case II, mean delay 3T/2")
    step.add_argument("--samples", type=bounded_int("--samples", max_value=MAX_STEP_SAMPLES,
                                                     why="~10 MB of arrays"), default=None,
                      help="number of samples (default: until settled)")
    _mode_argument(step)
    _output_arguments(step)
    step.set_defaults(func=run_step)

    des = sub.add_parser("design", help="design quantities at a target damping ratio",
                         description="Damping, frequency, phase and force error at zeta "
                                     "(Figs. 10-13); explicit flags override --profile.")
    des.add_argument("--profile", help="built-in profile (pitch axis, else the first)")
    des.add_argument("--mass", type=positive_float("--mass"), default=None, help="m [kg]")
    _loop_arguments(des, required=False)
    des.add_argument("--zeta", type=positive_float("--zeta"), default=None,
                     help="target damping ratio (default 0.7 or the profile's)")
    des.add_argument("--damping", type=non_negative_float("--damping"), default=None,
                     help="compensated mode: the loader's hardware damping [N s/m] "
                          "(default: the profile's, else b_c = 2 zeta sqrt(K_eff m))")
    _mode_argument(des)
    _output_arguments(des)
    des.set_defaults(func=run_design)

    charts = sub.add_parser("charts", help="Figs. 10-13 and Table I (PNG, CSV, Markdown)",
                            description="Reproduce Table I and the Fig. 10-13 families.")
    charts.add_argument("--out", type=Path, default=None,
                        help="output directory (default: print the tables)")
    charts.add_argument("--points", type=bounded_int("--points", max_value=MAX_CHART_POINTS), default=100,
                        help="abscissa points per curve")
    charts.add_argument("--force", action="store_true",
                        help="overwrite chart files that already exist in --out")
    charts.set_defaults(func=run_charts)


def _loop_arguments(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--gradient", type=non_negative_float("--gradient"), required=required,
                   default=None, help="spring gradient K [N/m]")
    p.add_argument("--period", type=positive_float("--period"), required=required,
                   default=None, help="sample period T [s]")
    p.add_argument("--bob-weight", type=non_negative_float("--bob-weight"), default=None,
                   help="bob-weight gain K1 = K_b C2 [N/rad] (default 0)")
    p.add_argument("--gearing", type=non_negative_float("--gearing"), default=None,
                   help=f"elevator gearing K2 [rad/m] (default {paper.GEARING_RAD_PER_M})")
    p.add_argument("--actuator-lag", type=non_negative_float("--actuator-lag"), default=None,
                   help="actuator lag tau [s] (default 0: no lag)")


def _mode_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("legacy", "compensated"), default="legacy",
                   help="legacy: the paper's sampled loop (F = K x[n-1]); compensated: the "
                        "z-domain law of issue 12 (order 4, see loader_rt.analysis.compensated)")
    p.add_argument("--sample-delay", type=non_negative_float("--sample-delay"), default=0.0,
                   help="compensated mode: age of the loader's state sample at the frame "
                        "instant [s] (default 0)")


def _output_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--us-units", action="store_true",
                   help="read mass/damping/gradient/bob weight/gearing in slug, lb s/ft, "
                        "lb/ft, lb/rad, rad/ft (output stays SI)")


#: The config key whose range (``loader_rt.config.RANGES``) bounds each quantity: the
#: analysis takes what a profile may hold, so a run of the same numbers is accepted too.
_RANGE_KEYS = {
    "mass": "axes.mass_kg", "damping": "axes.hardware_damping_n_s_per_m",
    "software_damping": "axes.software_damping_n_s_per_m", "gradient": "axes.gradient_n_per_m",
    "gearing": "axes.gearing_rad_per_m", "period": "period_s",
    "actuator_lag": "axes.actuator_lag_s", "zeta": "axes.zeta",
    "sample_delay": "loader.transport_delay_s",
}
#: K1 = K_b C2 [N/rad]: the product of the largest bob weight and n_z gain a profile holds.
_BOB_WEIGHT_N_PER_RAD = Range(0.0, RANGES["axes.bob_weight_n_per_g"].hi
                              * RANGES["axes.nz_c2_g_per_rad"].hi, "N/rad")


def _si(args: argparse.Namespace, name: str, value: float | None) -> float | None:
    """``value`` in SI (``--us-units`` converted), checked against its range (one line
    naming the flag: the analysis of a 1e300 kg stick is overflow, not physics)."""
    if value is None:
        return value
    if args.us_units and name in _US:
        value = value * _US[name][2]
    bounds = _BOB_WEIGHT_N_PER_RAD if name == "bob_weight" else RANGES.get(
        _RANGE_KEYS.get(name, ""))
    if bounds is not None:
        bounds.check(f"--{name.replace('_', '-')}", value)
    return value


# --------------------------------------------------------------------------- step


def run_step(args: argparse.Namespace) -> int:
    """Run ``analyze step``."""
    loop = Loop(
        mass_kg=_si(args, "mass", args.mass),
        damping_n_s_per_m=_si(args, "damping", args.damping),
        gradient_n_per_m=_si(args, "gradient", args.gradient),
        period_s=_si(args, "period", args.period),
        software_damping_n_s_per_m=_si(args, "software_damping", args.software_damping),
        bob_weight_n_per_rad=_si(args, "bob_weight", args.bob_weight) or 0.0,
        gearing_rad_per_m=_si(args, "gearing", args.gearing) if args.gearing is not None
        else paper.GEARING_RAD_PER_M,
        actuator_lag_s=_si(args, "actuator_lag", args.actuator_lag) or 0.0,
    )
    if args.mode == "compensated":
        des = _comp.design_compensated(loop, 0.7, allow_unstable_law=True,
                                       sample_delay_s=_si(args, "sample_delay",
                                                          args.sample_delay) or 0.0)
        result = report.compensated_step_report(des, case=args.case, samples=args.samples)
        if args.json:
            print(json.dumps(result, indent=2))
            return 0
        print(_table(f"unit step, compensated mode, T = {float(loop.period) * 1e3:.3f} ms",
                     [(k, _fmt(v, 4) if isinstance(v, float) else str(v), "")
                      for k, v in result.items() if not isinstance(v, list | dict)]))
        return 0
    result = report.step_report(loop, case=args.case, samples=args.samples)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    title = (f"unit step, case {'I (sync)' if args.case == 'sync' else 'II (async)'}, "
             f"T = {float(loop.period) * 1e3:.3f} ms, {result['samples']} samples")
    rows = [
        ("stable (eigenvalues)", "yes" if result["stable"] else "NO", ""),
        ("spectral radius", f"{result['spectral_radius']:.4f}", ""),
        ("overshoot (peak / static)", _fmt(result["overshoot"], 3), "continuous "
         + _fmt(result["continuous_overshoot"], 3)),
        ("omega_n from step response", _fmt(result["omega_n"], 2, " rad/s"), ""),
        ("zeta from step response", _fmt(result["zeta"], 3), ""),
        ("omega_n from poles", _fmt(result["omega_n_poles"], 2, " rad/s"),
         "continuous " + _fmt(result["continuous_omega_n_poles"], 2, " rad/s")),
        ("zeta from poles", _fmt(result["zeta_poles"], 3),
         "continuous " + _fmt(result["continuous_zeta_poles"], 3)),
        ("omega_c", _fmt(result["omega_c"], 2, " rad/s"), ""),
        ("stable for damping above", _fmt(result["stable_min_damping"], 2, " N s/m"), ""),
    ]
    print(_table(title, rows))
    return 0


# --------------------------------------------------------------------------- design


def _profile_axis(name: str) -> tuple[AxisConfig, float, str]:
    profile = load_profile(name)
    axis = _model.pitch_or_first(profile)
    return axis, profile.period_s, f"{profile.name} ({axis.axis.label})"


def run_design(args: argparse.Namespace) -> int:
    """Run ``analyze design``."""
    values: dict[str, float] = {"bob_weight": 0.0, "gearing": paper.GEARING_RAD_PER_M,
                                "actuator_lag": 0.0, "zeta": 0.7, "software_damping": 0.0}
    source = "command line"
    if args.profile is not None:
        axis, period, source = _profile_axis(args.profile)
        values.update(mass=axis.mass_kg, gradient=_model.local_gradient(axis), period=period,
                      hardware_damping=axis.hardware_damping_n_s_per_m,
                      bob_weight=axis.bob_weight_n_per_rad, gearing=axis.gearing_rad_per_m,
                      actuator_lag=axis.actuator_lag_s, zeta=axis.zeta,
                      software_damping=axis.software_damping_n_s_per_m)
    for name in ("mass", "gradient", "bob_weight", "gearing"):
        given = _si(args, name, getattr(args, name))
        if given is not None:
            values[name] = given
    for name in ("period", "actuator_lag", "zeta"):
        if getattr(args, name) is not None:
            values[name] = float(getattr(args, name))
            _si(args, name, values[name])  # the range check
    for name in ("mass", "gradient", "period"):
        if name not in values:
            raise ConfigError(f"--{name} is required (or give --profile NAME)")
    loop = Loop(values["mass"], 0.0, values["gradient"], values["period"],
                software_damping_n_s_per_m=values["software_damping"],
                bob_weight_n_per_rad=values["bob_weight"], gearing_rad_per_m=values["gearing"],
                actuator_lag_s=values["actuator_lag"])
    if args.mode == "compensated":
        b_hw = (_si(args, "damping", args.damping) if args.damping is not None
                else values.get("hardware_damping"))
        if b_hw is None:
            b_hw = float(continuous_damping(loop, values["zeta"]))
        des = _comp.design_compensated(loop.replace(damping_n_s_per_m=b_hw), values["zeta"],
                                       allow_unstable_law=True,
                                       sample_delay_s=_si(args, "sample_delay",
                                                          args.sample_delay) or 0.0)
        result = report.compensated_design_report(des)
        result["source"] = source
        if args.json:
            print(json.dumps(result, indent=2))
            return 0
        print(_compensated_text(result))
        return 0
    result = report.design_report(loop, values["zeta"])
    result["source"] = source
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(_design_text(result))
    return 0


def _compensated_text(r: dict[str, Any]) -> str:
    mg = r["margins"]
    rows = [
        ("continuous natural frequency omega_c", _fmt(r["omega_c"], 2, " rad/s"), ""),
        ("hardware damping", _fmt(r["hardware_damping_n_s_per_m"], 2, " N s/m"),
         f"{_fmt(r['damping_ratio'], 2)} x b_c"),
        ("natural frequency omega_n (poles)", _fmt(r["omega_n"], 2, " rad/s"),
         f"{_fmt(r['frequency_ratio'], 3)} x omega_c"),
        ("damping ratio (poles)", _fmt(r["zeta_poles"], 3), ""),
        ("closed-loop poles |z|", ", ".join(f"{p['abs']:.3f}" for p in r["poles"]), ""),
        ("law's own poles, max |z|", _fmt(r["law_pole_radius"], 3),
         "must be < 1 (clamped stick)"),
        ("extra phase lag at 1 Hz", _fmt(r["phase_lag_deg_1hz"], 2, " deg"), ""),
        ("stiffness error at 1 Hz", f"{r['stiffness_error_1hz'] * 100:+.2f} %", ""),
        ("mass mismatch, omega_n >= 0.9 omega_c",
         f"{mg['mass_factor_ratio_0.9'][0]:.2f} .. {mg['mass_factor_ratio_0.9'][1]:.2f}", "x m"),
        ("damping mismatch, omega_n >= 0.9 omega_c",
         f"{mg['damping_factor_ratio_0.9'][0]:.2f} .. {mg['damping_factor_ratio_0.9'][1]:.2f}",
         "x b"),
    ]
    return _table(f"compensated design at zeta = {r['zeta_poles']:.2f}: {r['source']} "
                  f"(omega_c T / 2 pi = {r['omega_c_t_over_2pi']:.3f})", rows)


def _design_text(r: dict[str, Any]) -> str:
    title = (f"design at zeta = {r['zeta']:.2f}: {r['source']}, T = {r['period_s'] * 1e3:.3f} ms "
             f"(omega_c T / 2 pi = {r['omega_c_t_over_2pi']:.3f})")
    params = (f"m = {r['mass_kg']:g} kg, K = {r['gradient_n_per_m']:g} N/m, "
              f"K1 = {r['bob_weight_n_per_rad']:g} N/rad, K2 = {r['gearing_rad_per_m']:g} rad/m, "
              f"tau = {r['actuator_lag_s']:g} s")
    err = r["force_error_1hz"]
    rows = [
        ("continuous natural frequency omega_c", _fmt(r["omega_c"], 2, " rad/s"), ""),
        ("damping, continuous loop b_c", _fmt(r["b_continuous"], 2, " N s/m"), ""),
        ("damping, sampled loop b_sampled", _fmt(r["b_sampled"], 2, " N s/m"),
         f"{_fmt(r['damping_ratio'], 2)} x b_c  (Fig. 10)"),
        ("sampled natural frequency omega_n", _fmt(r["omega_n"], 2, " rad/s"),
         f"{_fmt(r['frequency_ratio'], 3)} x omega_c  (Fig. 11)"),
        ("  same, from step response", _fmt(r["omega_n_step_estimate"], 2, " rad/s"),
         "paper's estimate"),
        ("extra phase lag at 1 Hz", _fmt(r["phase_lag_deg_1hz"], 2, " deg"), "(Fig. 12)"),
        ("gradient-force error at 1 Hz",
         "n/a" if err is None else f"{err * 100:+.1f} %", "heavier stick  (Fig. 13)"),
        ("stable for hardware damping above", _fmt(r["stable_min_damping"], 2, " N s/m"), ""),
    ]
    return _table(title, rows) + f"\n  {params}"


# --------------------------------------------------------------------------- charts


def _fmt(value: float | None, digits: int, unit: str = "") -> str:
    return "n/a" if value is None else f"{value:.{digits}f}{unit}"


def _table(title: str, rows: Sequence[tuple[str, str, str]]) -> str:
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [title]
    lines += [f"  {a:<{w0}}  {b:>{w1}}  {c}".rstrip() for a, b, c in rows]
    return "\n".join(lines)


def run_charts(args: argparse.Namespace) -> int:
    """Run ``analyze charts``."""
    if args.out is not None:
        try:
            written = write_charts(args.out, args.points, force=args.force)
        except OSError as err:  # /proc/charts, a read-only or full disk ...
            raise ConfigError(f"--out {args.out}: cannot write the charts: "
                              f"{err.strerror or err}") from err
        for path in written:
            print(path)
        return 0
    print("Table I (peak normalised position, case I, no bob weight, b1 = 0)")
    print(table_one_markdown(table_one_rows()))
    x = np.array([0.01, 0.025, 0.05, 0.1, 0.15, 0.2, 0.25])
    gradients, d = legacy_family(x)
    cf = compensated_family(x)
    print("\nFigs. 10-13 at zeta = 0.7 (abscissa omega_c T / 2 pi)")
    head = "| quantity | K [N/m] | " + " | ".join(f"{v:g}" for v in x) + " |"
    print(head)
    print("|---|---|" + "---|" * len(x))
    for _stem, field, label, _title in CHART_FIELDS:
        data = np.asarray(getattr(d, field), dtype=float)
        scale = 100.0 if field == "force_error" else 1.0
        for i, g in enumerate(gradients):
            if field in ("damping_ratio", "frequency_ratio") and i != 1:
                continue  # nondimensional: identical for every gradient
            cells = " | ".join(f"{v * scale:.3g}" for v in data[i])
            print(f"| {label} | {g:.0f} | {cells} |")
            cdata = np.asarray(getattr(cf, COMPENSATED_FIELD[field]), dtype=float)
            cells = " | ".join(f"{v * scale:.3g}" for v in cdata[i])
            print(f"| compensated: {label} | {g:.0f} | {cells} |")
    return 0
