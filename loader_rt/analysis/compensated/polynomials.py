"""Polynomial helpers of the compensated design: ascending coefficients (numpy's
``polynomial`` convention), sums of different lengths, products of many factors."""

from __future__ import annotations

from typing import Any

import numpy as np

from loader_rt.analysis.loop import FloatArray

_poly = np.polynomial.polynomial


def add(*polys: FloatArray) -> FloatArray:
    """Sum of polynomials of any lengths (complex if any is)."""
    n = max(len(p) for p in polys)
    out = np.zeros(n, dtype=np.complex128 if any(np.iscomplexobj(p) for p in polys) else float)
    for p in polys:
        out[: len(p)] += p
    return out


def mul(*polys: Any) -> FloatArray:
    """Product of polynomials (scalars count as constants)."""
    out = np.array([1.0])
    for p in polys:
        out = _poly.polymul(out, np.atleast_1d(p))
    return out


def pad_rows(cols: FloatArray, size: int) -> FloatArray:
    """A matrix of column polynomials padded with zero rows to ``size`` coefficients."""
    out = np.zeros((size, cols.shape[1]))
    out[: cols.shape[0]] = cols
    return out
