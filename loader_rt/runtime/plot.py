"""``loader-rt run --sim --plot FILE.png``: time histories of a simulated run.

Stick position and loader force per axis at the loader's rate (the paper's
Fig. 8 for the sampled loop), the flight model's normal load factor ``n_z``
(Fig. 7 for a real aircraft) and its dynamic pressure when it varies. Needs
matplotlib (``pip install 'loader-rt[plots]'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from loader_rt.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from loader_rt.runtime.daemon import Daemon


def plot_run(daemon: Daemon, path: Path) -> Path:
    """Draw the run of ``daemon`` (after :meth:`Daemon.run`) into ``path`` (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plot needs matplotlib: pip install 'loader-rt[plots]'") from None
    loop, world = daemon.loop, daemon.world
    if loop is None or world is None:
        raise ConfigError("--plot draws a simulated run (--sim)")
    flight = loop.flight_trace
    q = np.asarray(flight.command_n)
    panels = 2 + (1 if flight.time_s else 0) + (1 if q.size and np.ptp(q) > 1.0 else 0)
    fig, axs = plt.subplots(panels, 1, sharex=True, figsize=(8, 2.2 * panels + 0.6))
    ax_x, ax_f = axs[0], axs[1]
    for axis, trace in sorted(world.traces.items()):
        t = np.asarray(trace.time_s)
        ax_x.plot(t, np.asarray(trace.position_m) * 1e3, lw=1, label=axis.label)
        ax_f.plot(t, np.asarray(trace.force_n), lw=1, label=axis.label)
    ax_x.set_ylabel("stick position [mm]")
    ax_f.set_ylabel("loader force [N]")
    ax_x.legend(loc="upper right", fontsize="small")
    if flight.time_s:
        t = np.asarray(flight.time_s)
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
