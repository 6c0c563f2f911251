"""Bob-weight force from the flight model's normal load factor (brief section 1).

The paper's two choices (its Fig. 7), as a pure function of the flight state
and the configuration:

- **total** (Fig. 7(a)): ``F_bob = K_b (n_z - 1)`` from the model's total
  ``n_z``, all of it in the fast (per-frame) path.
- **manoeuvre** (Fig. 7(b)): only the manoeuvre part ``K_b (n_z - n_ref)``
  is in the fast path. The 1-g/trim part is trimmed out: the aircraft was
  trimmed with the stick at rest, so the bob weight's pull at the trimmed
  ``n_trim`` is balanced by the trim and not felt. ``n_ref`` is ``n_trim``,
  held (``trim_follow_s = inf``), or follows ``n_z`` through a first-order
  lag of time constant ``trim_follow_s`` (a slowly re-trimmed reference); what
  it has followed, ``K_b (n_ref - n_trim)``, is a slow trim force. Total:
  ``K_b (n_z - n_trim)``, zero hands-off at the trimmed condition.

With ``total``, the trimmed condition carries ``K_b (n_trim - 1)``: a
body-axis accelerometer reads ~0.99 g in level flight (``cos alpha``), so a
44.5 N/g bob weight leaves ~0.3 N at trim (the stick rests ~0.1 mm off
centre), and in gradient mode (brief section 6) that offset sits inside the
division ``F / x`` and the centre guard. With ``manoeuvre`` only the fast part
is divided into a gradient ``K_b Delta n_z / x``; the trim part is a constant
force (``F_ff``).

Sign: positive force resists positive (pull) stick, like the spring: more
``n_z`` pushes the stick forward, as a real bob weight does.

Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from loader_rt.flight.config import BobWeightMode


@dataclass(frozen=True, slots=True)
class BobState:
    """What the bob-weight function remembers between frames."""

    n_ref_g: float = 1.0
    """Reference load factor of the manoeuvre mode's fast part."""
    n_trim_g: float = 1.0
    """Load factor of the trimmed condition (trimmed out: no force)."""


@dataclass(frozen=True, slots=True)
class BobForce:
    """One frame's bob-weight force, split by path."""

    manoeuvre_n: float
    """Fast part: per frame (legacy) or resolved into the gradient (gradient mode)."""
    trim_n: float
    """Slow part: a constant-force offset (``F_ff``)."""

    @property
    def total_n(self) -> float:
        return self.manoeuvre_n + self.trim_n


def initial_bob_state(trim_n_z_g: float) -> BobState:
    """State at the trimmed condition: the reference is the trimmed ``n_z``."""
    n = trim_n_z_g if math.isfinite(trim_n_z_g) else 1.0
    return BobState(n_ref_g=n, n_trim_g=n)


def bob_weight(
    mode: BobWeightMode,
    bob_weight_n_per_g: float,
    n_z_g: float,
    state: BobState,
    *,
    period_s: float,
    trim_follow_s: float = math.inf,
) -> tuple[BobState, BobForce]:
    """Bob-weight force for this frame's ``n_z_g``; returns the new state too.

    A non-finite ``n_z_g`` is treated as the reference (no manoeuvre force),
    never propagated.
    """
    k_b = bob_weight_n_per_g
    if not math.isfinite(n_z_g):
        n_z_g = state.n_ref_g if mode is BobWeightMode.MANOEUVRE else 1.0
    if mode is BobWeightMode.TOTAL:
        return state, BobForce(manoeuvre_n=k_b * (n_z_g - 1.0), trim_n=0.0)
    n_ref = state.n_ref_g
    if math.isfinite(trim_follow_s):
        n_ref += (n_z_g - n_ref) * (1.0 - math.exp(-period_s / trim_follow_s))
    return (BobState(n_ref, state.n_trim_g),
            BobForce(manoeuvre_n=k_b * (n_z_g - n_ref), trim_n=k_b * (n_ref - state.n_trim_g)))
