"""``loader-rt run --sim --plot FILE.png``: time histories of a simulated run.

Stick position and loader force per axis at the loader's rate (the paper's
Fig. 8 for the sampled loop), the flight model's normal load factor ``n_z``
(Fig. 7 for a real aircraft) and its dynamic pressure when it varies. On a
real clock (``--clock real``, the loader beside the feel computer in real
time) the loader's own trace is not kept: the stick position the feel
computer received and the force it commanded, at the frame rate, are drawn
instead. Needs matplotlib (``pip install 'loader-rt[plots]'``); everything
that could stop the drawing (no matplotlib, no --sim, not a PNG, a directory
that cannot be written) is refused by :func:`check_plot` before anything
engages.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from loader_rt.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from loader_rt.runtime.daemon import Daemon


def check_plot(path: Path, *, sim: bool, duration_given: bool = True) -> None:
    """Refuse (one-line ``ConfigError``) a ``--plot`` that could not be drawn, before
    anything engages."""
    import importlib.util
    import os

    if not sim:
        raise ConfigError("--plot draws the simulated run: it needs --sim")
    if path.suffix.lower() != ".png":
        raise ConfigError(f"--plot writes a PNG: give a FILE.png, got {str(path)!r}")
    if importlib.util.find_spec("matplotlib") is None:
        raise ConfigError("--plot needs matplotlib: pip install 'loader-rt[plots]'")
    where = path.parent if str(path.parent) else Path(".")
    if not where.is_dir() or not os.access(where, os.W_OK):
        raise ConfigError(f"--plot: cannot write into {str(where)!r}")


def plot_run(daemon: Daemon, path: Path) -> Path:
    """Draw the run of ``daemon`` (after :meth:`Daemon.run`) into ``path`` (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plot needs matplotlib: pip install 'loader-rt[plots]'") from None
    loop, world = daemon.loop, daemon.world
    if loop is None:
        raise ConfigError("--plot: the run did not start")
    flight = loop.flight_trace
    q = np.asarray(flight.command_n)
    panels = 2 + (1 if flight.time_s else 0) + (1 if q.size and np.ptp(q) > 1.0 else 0)
    fig, axs = plt.subplots(panels, 1, sharex=True, figsize=(8, 2.2 * panels + 0.6))
    ax_x, ax_f = axs[0], axs[1]
    if world is not None:  # the simulated world: the loader's own trace
        origin = 0.0
        for axis, trace in sorted(world.traces.items()):
            t = np.asarray(trace.time_s)
            ax_x.plot(t, np.asarray(trace.position_m) * 1e3, lw=1, label=axis.label)
            ax_f.plot(t, np.asarray(trace.force_n), lw=1, label=axis.label)
        ax_f.set_ylabel("loader force [N]")
    else:  # real clock: what the feel computer received and commanded, per frame
        starts = [rt.trace.time_s[0] for rt in loop.axes.values() if rt.trace.time_s]
        origin = min(starts) if starts else 0.0
        for axis, rt in sorted(loop.axes.items()):
            t = np.asarray(rt.trace.time_s) - origin
            ax_x.plot(t, np.asarray(rt.trace.position_m) * 1e3, lw=1, label=axis.label)
            ax_f.plot(t, np.asarray(rt.trace.command_n), lw=1, label=axis.label)
        ax_f.set_ylabel("commanded force [N]")
    ax_x.set_ylabel("stick position [mm]")
    ax_x.legend(loc="upper right", fontsize="small")
    if flight.time_s:
        t = np.asarray(flight.time_s) - origin
        axs[2].plot(t, np.asarray(flight.position_m), lw=1, color="tab:red")
        axs[2].set_ylabel("n_z [g]")
        if panels == 4:
            axs[3].plot(t, q / 1e3, lw=1, color="tab:green")
            axs[3].set_ylabel("q [kPa]")
    axs[-1].set_xlabel("time [s]")
    s: dict[str, Any] = daemon.summary or {}
    title = (f"{s.get('profile', daemon.profile.name)}: {s.get('mode', '')} mode, "
             f"T = {daemon.profile.period_s * 1e3:g} ms, input {daemon.options.pilot}")
    ac = s.get("aircraft")
    if ac:
        title += f", {ac['model']} at {ac['condition']['airspeed_kts']:g} kt"
    fig.suptitle(title, fontsize="medium")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise ConfigError(f"cannot write plot {str(path)!r}: {err.strerror}") from err
    finally:
        plt.close(fig)
    return path


__all__ = ["plot_run"]
