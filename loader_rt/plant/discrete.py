"""Exact discretisation of the stick's linear dynamics over one inner step (brief section 7).

Pure and cached by argument: :func:`discretise` is what every integration path of
:mod:`loader_rt.plant.dynamics` and :mod:`loader_rt.plant.held` steps with.
"""

from __future__ import annotations

import functools
import math

__all__ = ["discretise", "inner_steps", "step_key"]


def _mm(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    return (a[0] * b[0] + a[1] * b[2], a[0] * b[1] + a[1] * b[3],
            a[2] * b[0] + a[3] * b[2], a[2] * b[1] + a[3] * b[3])


@functools.lru_cache(maxsize=1024)
def discretise(
    mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float, step_s: float
) -> tuple[float, float, float, float, float, float, float, float]:
    """Exact discretisation of ``m x'' + c x' + k x = u`` over ``step_s``.

    With ``z = (x, x')``, ``A = [[0, 1], [-k/m, -c/m]]``, ``B = (0, 1/m)`` and the input
    linear over the step, ``u(t0 + s) = u0 + (u1 - u0) s / h``:
    ``z(h) = Phi z(0) + G0 u0 + G1 (u1 - u0)`` with ``Phi = exp(A h)``,
    ``G0 = h phi1(A h) B``, ``G1 = h phi2(A h) B`` (``phi_j(M) = sum M^n / (n + j)!``).

    Computed by scaling and squaring of the Taylor series (valid for any sign of the
    discriminant, including ``k = 0`` and ``c = 0``) and cached per argument tuple.

    Returns
    -------
    tuple
        ``(phi00, phi01, phi10, phi11, g0_x, g0_v, g1_x, g1_v)``
    """
    h = step_s
    a10 = -stiffness_n_per_m / mass_kg
    a11 = -damping_n_s_per_m / mass_kg
    norm = max(h, (abs(a10) + abs(a11)) * h)
    j = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    hs = h / (1 << j)
    m = (0.0, hs, a10 * hs, a11 * hs)
    term = (1.0, 0.0, 0.0, 1.0)
    phi = [1.0, 0.0, 0.0, 1.0]
    # Only the second columns of phi1 and phi2 are needed (B = (0, 1/m)).
    p1 = [0.0, 1.0]
    p2 = [0.0, 0.5]
    n = 0
    while True:
        n += 1
        term = _mm(term, m)
        term = (term[0] / n, term[1] / n, term[2] / n, term[3] / n)
        for i in range(4):
            phi[i] += term[i]
        w1 = 1.0 / (n + 1)
        w2 = w1 / (n + 2)
        p1[0] += term[1] * w1
        p1[1] += term[3] * w1
        p2[0] += term[1] * w2
        p2[1] += term[3] * w2
        if max(abs(term[0]), abs(term[1]), abs(term[2]), abs(term[3])) < 1e-20 or n > 40:
            break
    b = hs / mass_kg
    g0x, g0v = p1[0] * b, p1[1] * b
    g1x, g1v = p2[0] * b, p2[1] * b
    f = (phi[0], phi[1], phi[2], phi[3])
    for _ in range(j):
        # Doubling: G1(2h) = (Phi G1 + G0 + G1) / 2, G0(2h) = Phi G0 + G0, Phi(2h) = Phi^2.
        n1x = 0.5 * (f[0] * g1x + f[1] * g1v + g0x + g1x)
        n1v = 0.5 * (f[2] * g1x + f[3] * g1v + g0v + g1v)
        n0x = f[0] * g0x + f[1] * g0v + g0x
        n0v = f[2] * g0x + f[3] * g0v + g0v
        g1x, g1v, g0x, g0v = n1x, n1v, n0x, n0v
        f = _mm(f, f)
    return (f[0], f[1], f[2], f[3], g0x, g0v, g1x, g1v)


def step_key(step_s: float) -> float:
    """``step_s`` quantised to 1 ps, so float noise in ``t1 - t0`` reuses cached coefficients."""
    return round(step_s * 1e12) * 1e-12


def inner_steps(span_s: float, inner_step_s: float) -> int:
    """Equal inner steps no longer than ``inner_step_s`` (to rounding) that make ``span_s``."""
    return max(1, math.ceil(span_s / inner_step_s - 1e-6))
