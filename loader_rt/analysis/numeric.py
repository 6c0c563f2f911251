"""Small numeric rules every report shares: a finite value or ``None``, the median of
sample spacings. One place, so a JSON summary never carries ``NaN`` or ``inf`` and every
report treats a non-finite figure the same way."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt


def finite_or_none(value: Any, *, digits: int | None = None) -> float | None:
    """``float(value)``, rounded to ``digits`` when given; ``None`` when not finite
    (an unstable loop, a fit that found nothing): what a JSON report prints."""
    v = float(value)
    if not math.isfinite(v):
        return None
    return v if digits is None else round(v, digits)


def median(a: npt.NDArray[np.float64]) -> float:
    """``np.median`` of a 1-D array (same floats), without its first-call import of
    ``numpy.ma`` (about 8 ms: a fifth of a short simulated run)."""
    n = a.size
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    part = np.partition(a, (h - 1, h))
    return float((part[h - 1] + part[h]) / 2.0)
