"""Regenerate Table I and Figs. 8-13 of the 1977 Langley paper from loader_rt.analysis.

    python tools/reproduce_paper.py [--out out/paper] [--points 100]

Writes PNG + CSV per figure and Table I as CSV + Markdown (see tools/README.md).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from loader_rt.analysis import Loop, continuous_step_response, paper, step_response
from loader_rt.analysis.charts import write_charts

FIG8_DAMPING = 171.04
FIG9_DAMPING = 136.89
FIG9_BOB_WEIGHT_N_PER_G = 44.48
FIG9_LAGS_S = (0.0, 0.025, 0.05, 0.1)
DURATION_S = 1.0


def _plt():  # type: ignore[no-untyped-def]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        sys.exit("plots need matplotlib: pip install 'loader-rt[plots]'")
    return plt


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in zip(*columns, strict=True):
            w.writerow([f"{v:.6g}" for v in row])


def fig8(out: Path) -> list[Path]:
    """Step responses at b = 171.04 N s/m: continuous vs sampled at T = 1/32 and 1/16 s."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    cont_loop = Loop(paper.MASS_KG, FIG8_DAMPING, paper.GRADIENT_N_PER_M, 1 / 32)
    h = 1e-3
    cont = continuous_step_response(cont_loop, int(DURATION_S / h) + 1, time_step_s=h)
    ax.plot(cont.time_s, cont.position, "k-", label="continuous (all analog)")
    written = []
    _write_csv(out / "fig8_continuous.csv", ["time_s", "position_normalised"],
               [cont.time_s, cont.position])
    written.append(out / "fig8_continuous.csv")
    for t, style in ((1 / 32, "o-"), (1 / 16, "s--")):
        loop = cont_loop.replace(period_s=t)
        r = step_response(loop, int(DURATION_S / t) + 1)
        ax.plot(r.time_s, r.position, style, markersize=3, drawstyle="default",
                label=f"sampled, T = 1/{round(1 / t)} s (case I)")
        name = f"fig8_sampled_T1_{round(1 / t)}.csv"
        _write_csv(out / name, ["time_s", "position_normalised"], [r.time_s, r.position])
        written.append(out / name)
    ax.axhline(1.0, color="grey", linewidth=0.6)
    ax.set_xlabel("time after the step [s]")
    ax.set_ylabel("stick position / static position  x (K) / F")
    ax.set_title(f"Fig. 8: unit step in stick force, b = {FIG8_DAMPING} N s/m, no bob weight",
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig8.png", dpi=110)
    plt.close(fig)
    return [*written, out / "fig8.png"]


def fig9(out: Path) -> list[Path]:
    """Bob weight K_b = 44.48 N/g (K1 = K_b C2), b = 136.89 N s/m, several actuator lags."""
    plt = _plt()
    k1 = FIG9_BOB_WEIGHT_N_PER_G * paper.C2_G_PER_RAD
    t = 1 / 32
    lags = np.asarray(FIG9_LAGS_S)
    loop = Loop(paper.MASS_KG, FIG9_DAMPING, paper.GRADIENT_N_PER_M, t,
                bob_weight_n_per_rad=k1, gearing_rad_per_m=paper.GEARING_RAD_PER_M,
                actuator_lag_s=lags)
    n = int(DURATION_S / t) + 1
    r = step_response(loop, n)  # one vectorised call for every lag
    h = 1e-3
    c = continuous_step_response(loop, int(DURATION_S / h) + 1, time_step_s=h)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for i, tau in enumerate(lags):
        line, = ax.plot(r.time_s[i], r.position[i], "o-", markersize=3,
                        label=f"sampled, tau = {tau:g} s")
        ax.plot(c.time_s[i], c.position[i], "-", color=line.get_color(), alpha=0.45,
                linewidth=1.0, label=f"continuous, tau = {tau:g} s")
    ax.axhline(1.0, color="grey", linewidth=0.6)
    ax.set_xlabel("time after the step [s]")
    ax.set_ylabel("stick position / static position  x (K + K1 K2) / F")
    ax.set_title(f"Fig. 9: bob weight K_b = {FIG9_BOB_WEIGHT_N_PER_G} N/g, "
                 f"b = {FIG9_DAMPING} N s/m, T = 1/32 s", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "fig9.png", dpi=110)
    plt.close(fig)
    _write_csv(out / "fig9_sampled.csv",
               ["time_s", *[f"position_tau_{tau:g}_s" for tau in lags]],
               [r.time_s[0], *r.position])
    return [out / "fig9_sampled.csv", out / "fig9.png"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/paper"))
    parser.add_argument("--points", type=int, default=100, help="abscissa points (Figs. 10-13)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    written = fig8(args.out) + fig9(args.out) + write_charts(args.out, args.points)
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
