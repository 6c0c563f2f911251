"""Table I and the Fig. 10-13 chart families as data, CSV and PNG (brief sections 4-5),
with the compensated mode's counterparts beside legacy (issue 12).

The curves are computed here (pure numpy); :func:`write_charts` renders them (CSV always,
PNG with matplotlib, imported only when called). Used by ``loader-rt analyze charts`` and
``tools/reproduce_paper.py``.

Compensated counterparts, per abscissa ``omega_c T / 2 pi``:

- Fig. 10: the hardware damping the compensated mode needs, over ``b_c``: the smallest
  ``b_hw >= b_c`` for which the design is accepted and the law is stable on its own with
  ``|z| <= 0.9`` (:data:`LAW_RADIUS_MAX`; a clamped stick must not run away);
- Fig. 11: ``omega_n / omega_c`` of the closed-loop poles at that damping;
- Fig. 12: extra phase lag of stick position at 1 Hz against the all-analog loop;
- Fig. 13: the exact hybrid stiffness error at 1 Hz (legacy: the paper's force error).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from loader_rt.analysis import compensated as comp
from loader_rt.analysis import paper
from loader_rt.analysis.loop import FloatArray, Loop
from loader_rt.analysis.numeric import finite_or_none
from loader_rt.errors import AnalysisError, ConfigError, StabilityError

#: Largest accepted pole of the compensated law on its own, for the charts.
LAW_RADIUS_MAX = 0.9
_DAMPING_GRID = tuple(1.0 + 0.25 * i for i in range(13))  # 1 .. 4 b_c
_BISECT = 8

CHART_FIELDS = (
    ("fig10", "damping_ratio", "b_0.7 / b_c,0.7",
     "Fig. 10: sampled/continuous damping for zeta = 0.7 (one curve for all K)"),
    ("fig11", "frequency_ratio", "omega_n / omega_c",
     "Fig. 11: sampled/continuous natural frequency, zeta = 0.7 (one curve for all K)"),
    ("fig12", "phase_lag_deg", "additional phase lag at 1 Hz [deg]",
     "Fig. 12: additional stick-position phase lag at 1 Hz, zeta = 0.7"),
    ("fig13", "force_error", "gradient-force error at 1 Hz [%]",
     "Fig. 13: dynamic gradient-force error at 1 Hz, zeta = 0.7"),
)
#: The compensated quantity shown beside each legacy field.
COMPENSATED_FIELD = {"damping_ratio": "damping_ratio", "frequency_ratio": "frequency_ratio",
                     "phase_lag_deg": "phase_lag_deg", "force_error": "stiffness_error"}


def table_one_rows() -> list[dict[str, Any]]:
    """Table I as rows (``None`` = unstable by eigenvalues)."""
    t = paper.table_one()
    rows = []
    for i, b in enumerate(t.damping_n_s_per_m):
        rows.append({
            "damping_n_s_per_m": float(b),
            "continuous_t32": finite_or_none(t.continuous[i]),
            "recursive_t32": finite_or_none(t.recursive_32[i]) if t.stable_32[i] else None,
            "recursive_t16": finite_or_none(t.recursive_16[i]) if t.stable_16[i] else None,
        })
    return rows


def table_one_markdown(rows: list[dict[str, Any]]) -> str:
    """Table I as a Markdown table."""
    def cell(v: float | None) -> str:
        return "Unstable" if v is None else f"{v:.2f}"

    lines = ["| b [N s/m] | T = 1/32: continuous | recursive | T = 1/16: recursive |",
             "|---|---|---|---|"]
    lines += [f"| {r['damping_n_s_per_m']:.3f} | {cell(r['continuous_t32'])} | "
              f"{cell(r['recursive_t32'])} | {cell(r['recursive_t16'])} |" for r in rows]
    return "\n".join(lines)


def legacy_family(abscissa: Any) -> tuple[FloatArray, Any]:
    """``paper.chart_family`` without numpy's warnings for the unreachable points."""
    with np.errstate(all="ignore"):
        return paper.chart_family(abscissa)


@dataclass(frozen=True)
class CompensatedFamily:
    """Compensated counterparts of Figs. 10-13, arrays ``(len(gradients), len(abscissa))``;
    ``nan`` where no hardware damping up to 4 ``b_c`` gives an acceptable design."""

    gradients_n_per_m: FloatArray
    damping_ratio: FloatArray
    frequency_ratio: FloatArray
    phase_lag_deg: FloatArray
    stiffness_error: FloatArray


def _accepted(loop: Loop, zeta: float) -> comp.CompensatedDesign | None:
    try:
        des = comp.design_compensated(loop, zeta, allow_unstable_law=True)
    except (StabilityError, AnalysisError):
        return None
    if comp.law_pole_radius(des) > LAW_RADIUS_MAX:
        return None
    return des


def required_damping_factor(loop: Loop, zeta: float = 0.7) -> float:
    """Smallest ``b_hw / b_c >= 1`` (grid then bisection) giving an accepted compensated
    design whose law is stable on its own (``|z| <= LAW_RADIUS_MAX``); ``nan`` if none
    up to 4."""
    b_c = 2.0 * zeta * math.sqrt(float(loop.k_total) * float(loop.mass))
    prev = None
    for f in _DAMPING_GRID:
        if _accepted(loop.replace(damping_n_s_per_m=f * b_c), zeta) is not None:
            if prev is None:
                return f
            lo, hi = prev, f
            for _ in range(_BISECT):
                mid = 0.5 * (lo + hi)
                ok = _accepted(loop.replace(damping_n_s_per_m=mid * b_c), zeta) is not None
                lo, hi = (lo, mid) if ok else (mid, hi)
            return hi
        prev = f
    return math.nan


def compensated_family(
    abscissa: Any, *, mass_kg: float = paper.MASS_KG,
    gradient_n_per_m: float = paper.GRADIENT_N_PER_M,
    factors: tuple[float, ...] = paper.CHART_GRADIENT_FACTORS, zeta: float = 0.7,
) -> CompensatedFamily:
    """The compensated curves for the gradients ``factor * gradient_n_per_m``.

    The required damping factor is nondimensional (a function of ``omega_c T`` alone
    for the plain stick), so it is searched once per abscissa and used for every
    gradient; the 1 Hz figures are per gradient.
    """
    x = np.asarray(abscissa, dtype=np.float64)
    gradients = gradient_n_per_m * np.asarray(factors, dtype=np.float64)
    shape = (len(gradients), len(x))
    out = {k: np.full(shape, np.nan) for k in ("d", "f", "p", "s")}
    wc0 = math.sqrt(gradient_n_per_m / mass_kg)
    for j, xj in enumerate(x):
        probe = Loop(mass_kg, 0.0, gradient_n_per_m, float(xj) * 2 * math.pi / wc0)
        f = required_damping_factor(probe, zeta)
        if not math.isfinite(f):
            continue
        for i, k in enumerate(gradients):
            wc = math.sqrt(float(k) / mass_kg)
            b = f * 2.0 * zeta * math.sqrt(float(k) * mass_kg)
            des = _accepted(Loop(mass_kg, b, float(k), float(xj) * 2 * math.pi / wc), zeta)
            if des is None:
                continue
            s = comp.summary(des, with_margins=False)
            out["d"][i, j] = f
            out["f"][i, j] = s["frequency_ratio"]
            out["p"][i, j] = s["phase_lag_deg_1hz"]
            out["s"][i, j] = s["stiffness_error_1hz"]
    return CompensatedFamily(gradients_n_per_m=gradients, damping_ratio=out["d"],
                             frequency_ratio=out["f"], phase_lag_deg=out["p"],
                             stiffness_error=out["s"])


def chart_paths(out: Path) -> list[Path]:
    """The files :func:`write_charts` writes into ``out``."""
    stems = [s for s, *_ in CHART_FIELDS]
    return [out / f"{s}.{e}" for s in stems for e in ("csv", "png")] + [
        out / "table1.csv", out / "table1.md"]


def write_charts(out: Path, points: int = 100, *, force: bool = True) -> list[Path]:
    """Write Figs. 10-13 (PNG + CSV, legacy and compensated) and Table I (CSV + Markdown)
    into ``out``.

    With ``force=False`` an existing output (a file where the directory should be, or
    any chart file already there) is a one-line ``ConfigError``."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if not force:
        present = [p for p in chart_paths(out) if p.exists()]
        if present:
            raise ConfigError(f"--out {out}: {present[0].name} already exists "
                              "(use --force to overwrite)")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("plots need matplotlib: pip install 'loader-rt[plots]'") from None
    out.mkdir(parents=True, exist_ok=True)
    x = paper.chart_abscissa(points)
    gradients, d = legacy_family(x)
    cf = compensated_family(x)
    written: list[Path] = []
    for stem, field, ylabel, title in CHART_FIELDS:
        data = np.asarray(getattr(d, field), dtype=float)
        cfield = COMPENSATED_FIELD[field]
        cdata = np.asarray(getattr(cf, cfield), dtype=float)
        scale = 100.0 if field == "force_error" else 1.0
        path = out / f"{stem}.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["omega_c_T_over_2pi", *[f"{field}_K_{g:.2f}_N_per_m" for g in gradients],
                        *[f"compensated_{cfield}_K_{g:.2f}_N_per_m" for g in gradients]])
            for j, xj in enumerate(x):
                w.writerow([f"{xj:.6g}", *[f"{data[i, j]:.6g}" for i in range(len(gradients))],
                            *[f"{cdata[i, j]:.6g}" for i in range(len(gradients))]])
        written.append(path)
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        for i, g in enumerate(gradients):
            style = ("-", "--", ":")[i % 3]
            ax.plot(x, data[i] * scale, label=f"legacy, K = {g:.0f} N/m "
                    f"({paper.CHART_GRADIENT_FACTORS[i]:g} K_DMS)", linestyle=style, color="C0")
            ax.plot(x, cdata[i] * scale, label=f"compensated, K = {g:.0f} N/m",
                    linestyle=style, color="C3")
        ax.set_xlabel(r"$\omega_c T / 2\pi$ (sample period over natural period)")
        ax.set_ylabel(ylabel + ("  (compensated: exact stiffness error)"
                                if field == "force_error" else ""))
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        png = out / f"{stem}.png"
        fig.savefig(png, dpi=110)
        plt.close(fig)
        written.append(png)
    rows = table_one_rows()
    path = out / "table1.csv"
    with path.open("w", newline="") as fh:
        dw = csv.DictWriter(fh, fieldnames=list(rows[0]))
        dw.writeheader()
        for r in rows:
            dw.writerow({k: ("unstable" if v is None else v) for k, v in r.items()})
    written.append(path)
    md = out / "table1.md"
    md.write_text("Table I reproduction (peak normalised position, case I, no bob weight)\n\n"
                  + table_one_markdown(rows) + "\n", "utf-8")
    written.append(md)
    return written
