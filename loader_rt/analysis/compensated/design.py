"""The compensated design: one small linear solve for the law's ``2 d + 1`` gains (the
package docstring lists the conditions), then the refusals of
:mod:`~loader_rt.analysis.compensated.refusals`."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.compensated.law import (
    DEFAULT_MIN_MARGIN,
    DEFAULT_ROBUST,
    CompensatedDesign,
    default_order,
    target_pole_s,
)
from loader_rt.analysis.compensated.plant import Plant, plant_polynomials
from loader_rt.analysis.compensated.polynomials import add, mul, pad_rows
from loader_rt.analysis.compensated.refusals import check_law, check_margin
from loader_rt.analysis.loop import FloatArray, Loop
from loader_rt.errors import AnalysisError, ConfigError, StabilityError

_MASS_STEP = 1e-6  # relative step of the mass derivative (central difference)


def _affine(order: int, plant: Plant) -> tuple[FloatArray, FloatArray]:
    """``char(theta) = base + cols @ theta``: (base, cols) with cols[:, i] per gain.

    Written out from :func:`characteristic` (a shift by ``z^k`` is an index offset):
    ``base = z^d (L D + bob Nx)``, the column of ``alpha_i`` is ``z^(d-i) L Nx``, of
    ``beta`` ``z^(d-1) L Nv`` and of ``e_i`` ``z^(d-i) (L D + bob Nx)``.
    """
    d = order
    ld = add(mul(plant.lag, plant.d), plant.bob * plant.nx)
    lnx = mul(plant.lag, plant.nx)
    lnv = mul(plant.lag, plant.nv)
    size = d + len(ld)
    base = np.zeros(size)
    base[d:d + len(ld)] = ld
    out = np.zeros((size, 2 * d + 1))
    for i in range(1, d + 1):
        out[d - i:d - i + len(lnx), i - 1] = lnx
        out[d - i:d - i + len(ld), d + i] = ld
    out[d - 1:d - 1 + len(lnv), d] = lnv
    return base, out


def _rows_at(poly_cols: FloatArray, base: FloatArray, z: complex, deriv: int = 0
             ) -> tuple[npt.NDArray[np.complex128], complex]:
    """Value (or first derivative) at ``z`` of every column polynomial and of the base."""
    k = np.arange(poly_cols.shape[0])
    if deriv == 0:
        pw = z ** k
    else:
        pw = np.where(k > 0, k * z ** np.maximum(k - 1, 0), 0.0)
    row: npt.NDArray[np.complex128] = (pw @ poly_cols).astype(np.complex128)
    return row, complex(pw @ base)


def design_compensated(
    loop: Loop, zeta: float = 0.7, *, robust: tuple[str, ...] = DEFAULT_ROBUST,
    order: int | None = None, min_margin: float = DEFAULT_MIN_MARGIN,
    allow_unstable_law: bool = False, sample_delay_s: float = 0.0,
) -> CompensatedDesign:
    """Design the compensated law for one (scalar) ``loop`` and check its margin.

    Parameters
    ----------
    loop
        The modelled stick: ``mass_kg``, ``damping_n_s_per_m`` (the loader's hardware
        damping, at least the continuous ``2 zeta sqrt(K_eff m)``; about twice that at
        ``omega_c T / 2 pi = 0.2`` for a law that is stable on its own),
        ``gradient_n_per_m`` (the local gradient), ``period_s``, bob weight ``K1``,
        gearing ``K2`` and actuator lag ``tau``. ``software_damping_n_s_per_m`` is not
        used: the law supplies whatever damping ``zeta`` needs.
    zeta
        Target damping ratio of the dominant pair.
    robust
        ``("mass",)`` (default, order 4): ``dp/dm`` of the sampled loop equals that of the
        all-analog target, so a loader whose mass differs from the model moves the pair
        as the all-analog stick would (two equations). ``()``: the minimal order 2.
        (A damping condition as well, order 6, was tried: the law becomes violently
        unstable on its own and every margin collapses, so it is not offered.)
    order
        Compensator order ``d``; default :func:`default_order`.
    min_margin
        Refuse (``StabilityError``) any design with a closed-loop pole at
        ``|z| > 1 - min_margin`` (see :func:`margin_threshold`).
    allow_unstable_law
        Accept a law that is unstable on its own (see :func:`check_law`): analysis only.
    sample_delay_s
        How long before the frame instant the state was sampled (0: at the instant, the
        brief's loop). A known age is designed for exactly (one order more).
    """
    order = _checked_order(loop, zeta, robust, order, sample_delay_s)
    m, b, t = float(loop.mass), float(loop.b), float(loop.period)
    k1, k2, tau = float(loop.k1), float(loop.k2), float(loop.tau)
    k_eff = float(loop.k_total)
    k_x = float(loop.k) if tau > 0 else k_eff
    dly = float(sample_delay_s)
    plant = plant_polynomials(m, b, t, k1, k2, tau, dly)
    base, cols = _affine(order, plant)
    n = 2 * order + 1
    p = _target_pole_z(m, k_eff, zeta, t)
    rows: list[npt.NDArray[np.float64]] = []
    rhs: list[float] = []

    def add_complex(row: npt.NDArray[np.complex128], value: complex) -> None:
        rows.extend([row.real, row.imag])
        rhs.extend([-value.real, -value.imag])

    add_complex(*_rows_at(cols, base, p))
    # static stiffness: sum(alpha) = K_x (1 + sum(e))
    rows.append(np.r_[np.ones(order), 0.0, -k_x * np.ones(order)])
    rhs.append(k_x)
    for _name in robust:
        add_complex(*_mass_condition(order, base, cols, p, zeta, m, b, t, k1, k2, tau, dly,
                                     k_eff))
    n_zero = n - len(rows)
    if n_zero < 0 or n_zero > len(base) - 3:
        raise ConfigError(f"order {order} does not fit {len(robust)} robustness conditions "
                          f"(use order {default_order(tuple(robust), sample_delay_s)})")
    for j in range(n_zero):  # lowest coefficients vanish: n_zero poles at z = 0
        rows.append(cols[j])
        rhs.append(-float(base[j]))
    theta = _solve(np.array(rows), rhs, t, k_eff, m)
    des = CompensatedDesign(
        order=order, alpha=tuple(float(x) for x in theta[:order]), beta=float(theta[order]),
        e=tuple(float(x) for x in theta[order + 1:]), gradient_n_per_m=k_x,
        k_effective_n_per_m=k_eff, mass_kg=m, hardware_damping_n_s_per_m=b, period_s=t,
        zeta=zeta, bob_weight_n_per_rad=k1, gearing_rad_per_m=k2, actuator_lag_s=tau,
        target_pole_z=p, robust=tuple(robust), sample_delay_s=dly,
    )
    check_margin(des, min_margin)
    if not allow_unstable_law:
        check_law(des)
    return des


def _checked_order(loop: Loop, zeta: float, robust: tuple[str, ...], order: int | None,
                   sample_delay_s: float) -> int:
    """The arguments of :func:`design_compensated` checked; the order (default
    :func:`default_order`)."""
    if loop.shape != ():
        raise ConfigError("design_compensated takes one parameter set (a scalar Loop)")
    if tuple(robust) not in ((), ("mass",)):
        raise ConfigError(f"robust must be () or ('mass',), got {robust!r}")
    if not (0 < zeta < 2):
        raise ConfigError(f"zeta must be in (0, 2), got {zeta!r}")
    if order is None:
        order = default_order(robust, sample_delay_s)
    if not (2 <= order <= 12):
        raise ConfigError(f"order must be in 2 .. 12, got {order!r}")
    return order


def _target_pole_z(m: float, k_eff: float, zeta: float, t: float) -> complex:
    """The target pole ``exp(s_c T)``; refused beyond the Nyquist frequency."""
    s_c = target_pole_s(m, k_eff, zeta)
    if s_c.imag * t >= 0.99 * math.pi:
        raise StabilityError(
            f"compensated design refused at T = {t:g} s: the target damped frequency "
            f"{s_c.imag:.4g} rad/s is beyond the Nyquist frequency {math.pi / t:.4g} rad/s "
            "(a sampled loop cannot have it; shorten the period)")
    return complex(np.exp(s_c * t))


def _mass_condition(order: int, base: FloatArray, cols: FloatArray, p: complex, zeta: float,
                    m: float, b: float, t: float, k1: float, k2: float, tau: float,
                    dly: float, k_eff: float
                    ) -> tuple[npt.NDArray[np.complex128], complex]:
    """The robustness condition ``dp/dm`` (sampled loop) = ``dp/dm`` (all-analog target):
    a complex row and value (central differences in the mass)."""
    b_c = 2.0 * zeta * math.sqrt(k_eff * m)

    # dp/dm of the continuous target m s^2 + b_c s + K_eff (b_c fixed), mapped to z
    def s_of(mass: float) -> complex:
        r = np.roots([mass, b_c, k_eff])
        return complex(r[np.argmax(r.imag)]) if zeta < 1 else complex(np.max(r.real))

    h = _MASS_STEP * m
    dp = p * t * (s_of(m + h) - s_of(m - h)) / (2.0 * h)
    hi = plant_polynomials(m + h, b, t, k1, k2, tau, dly)
    lo = plant_polynomials(m - h, b, t, k1, k2, tau, dly)
    base_hi, cols_hi = _affine(order, hi)
    base_lo, cols_lo = _affine(order, lo)
    size = max(len(base_hi), len(base))
    dcols = (pad_rows(cols_hi, size) - pad_rows(cols_lo, size)) / (2.0 * h)
    dbase = (add(base_hi, np.zeros(size)) - add(base_lo, np.zeros(size))) / (2.0 * h)
    r_m, v_m = _rows_at(dcols, dbase, p)
    r_z, v_z = _rows_at(pad_rows(cols, size), add(base, np.zeros(size)), p, deriv=1)
    return r_m + dp * r_z, v_m + dp * v_z


def _solve(a: FloatArray, rhs: list[float], t: float, k_eff: float, m: float) -> FloatArray:
    """The gains from the equilibrated system ``a theta = rhs``; ``AnalysisError`` if it
    overflows or is singular."""
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(rhs))):
        raise AnalysisError(f"compensated design overflows at T = {t:g} s (parameters out "
                            "of range)")
    a_rows = np.linalg.norm(a, axis=1)
    if not np.all(a_rows > 0):
        raise AnalysisError(f"compensated design is singular at T = {t:g} s")
    a = a / a_rows[:, None]
    scale = np.linalg.norm(a, axis=0)  # equilibrate: the gains differ by orders of magnitude
    scale = np.where(scale > 0, scale, 1.0)
    a = a / scale
    cond = np.linalg.cond(a)
    if not np.isfinite(cond) or cond > 1e13:
        raise AnalysisError(
            f"compensated design is singular at T = {t:g} s (omega_c T / 2 pi = "
            f"{math.sqrt(k_eff / m) * t / (2 * math.pi):.2g}; below about 1e-3 the legacy "
            "loop is already continuous-like: use legacy mode)")
    theta: FloatArray = np.linalg.solve(a, np.array(rhs) / a_rows) / scale
    return theta
