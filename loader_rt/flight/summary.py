"""The ``aircraft`` block of a run summary, from bounded per-frame traces (pure).

Handling-qualities figure: **stick force per g**, the steady stick force over
the steady load-factor increment in a pull-up. The 1-g reference is the
trimmed ``n_z`` (a body-axis accelerometer reads ~0.99 g in trimmed level
flight, so ``n_z - 1`` would count that as manoeuvre): the embedded model's
trimmed state, or what a link measured (the first settled stretch of the
simulator's data, ``loader_rt.flight.link.TrimTracker``); never the last
packet's. Without a measured trim (the data never settled) there is no
stick force per g.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def _tail_mean(values: Sequence[float], fraction: float) -> float:
    n = max(1, int(len(values) * fraction))
    tail = values[-n:]
    return sum(tail) / len(tail)


def aircraft_block(
    *,
    aircraft: str,
    altitude_ft: float,
    airspeed_kts: float,
    trim_n_z_g: float | None,
    pitch_trim_norm: float | None,
    n_z_g: Sequence[float],
    stick_force_n: Sequence[float],
    frame_cost_us: dict[str, float] | None = None,
    link: str = "embedded",
    steady_fraction: float = 0.1,
) -> dict[str, Any]:
    """Summary of one run; ``steady`` values are means over the last ``steady_fraction``."""
    block: dict[str, Any] = {
        "model": aircraft,
        "link": link,
        "condition": {"altitude_ft": altitude_ft, "airspeed_kts": airspeed_kts},
        "trim": {"n_z_g": None if trim_n_z_g is None else round(trim_n_z_g, 4),
                 "pitch_trim_norm": None if pitch_trim_norm is None else round(pitch_trim_norm, 4),
                 "source": "embedded" if link == "embedded" else "measured"},
    }
    if n_z_g:
        nz_steady = _tail_mean(n_z_g, steady_fraction)
        block["n_z_peak_g"] = round(max(n_z_g), 4)
        block["n_z_steady_g"] = round(nz_steady, 4)
        if stick_force_n:
            f_steady = _tail_mean(stick_force_n, steady_fraction)
            block["stick_force_steady_n"] = round(f_steady, 3)
            dn = nz_steady - trim_n_z_g if trim_n_z_g is not None else 0.0
            block["stick_force_per_g_n"] = (
                round(f_steady / dn, 2) if abs(dn) > 0.02 and math.isfinite(f_steady) else None
            )
    if frame_cost_us is not None:
        block["frame_cost_us"] = frame_cost_us
    return block
