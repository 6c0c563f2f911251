"""Compensated force mode: a z-domain force law that gives a force-only loader at a
slow frame rate the continuous stick's poles (issue 12; brief sections 1, 2 and 5).

The loop is the brief's (sections 1-2): a continuous stick ``m x'' + b x' = F_s - f``
with the feedback ``f`` output through a zero-order hold one frame late. Only the law
computing ``f[n]`` (the force applied during ``[nT, (n+1)T)``) changes. It is a
fixed-order digital compensator that uses the sampled positions, the last sampled
velocity and the forces already applied (which the computer knows exactly):

    q[n] = sum_i alpha_i x[n-i] + beta v[n-1] - sum_i e_i q[n-i]      (i = 1 .. d)
    f[n] = q[n] + w[n]

``w[n]`` is the feed-forward part that is not compensated: the trim force, the
dynamic bob weight ``K1 delta_e[n]`` when the elevator actuator has a lag (the
brief's ``delta_e[n] = a4 delta_e[n-1] + a5 x[n-1]``) and, for a nonlinear spring,
the remainder ``F_s(x[n-1]) - K x[n-1]`` about the local gradient. ``q[n-i]`` is
always *applied force minus feed-forward*, so with a fade gain or a force limit the
law keeps an exact record of what the stick felt (this is what makes a fade by
output scaling stable, see below). Without actuator lag the bob weight is exactly
``K1 K2 x[n-1]`` (brief section 2) and is folded into the gradient the compensator
renders: ``K_x = K + K1 K2``.

Why this structure. With ``X/U`` the ZOH pulse transfer of the stick (``Nx(z) / D(z)``,
``D = (z - 1)(z - a3)``, ``Nx = a2 z + m a1^2 - a2 a3``) and ``V/U = a1 (z - 1) / D``,
the law is ``Q = (nx X + nv V) / den`` with ``den = z^d + e_1 z^(d-1) + ... + e_d``,
``nx = sum alpha_i z^(d-i)``, ``nv = beta z^(d-1)``; strictly proper, so the one-frame
delay is respected. The closed-loop characteristic polynomial

    char(z) = den L D + (nx L + K1 a5 den) Nx + nv L a1 (z - 1),   L = z - a4 (lag) or 1

is *affine* in the ``2d + 1`` gains ``theta = (alpha, beta, e)``, so every design
condition below is one linear equation and the design is one small linear solve:

1. the dominant pair at the continuous poles ``p = exp(s_c T)``,
   ``s_c = omega_c (-zeta + j sqrt(1 - zeta^2))``, ``omega_c = sqrt((K + K1 K2) / m)``
   (two real equations);
2. exact static stiffness: ``nx(1) = K_x den(1)`` (the spring feels right at rest);
3. robustness to the stick mass (order 4): ``dp/dm`` of the sampled loop equals that
   of the continuous target ``m s^2 + b_c s + K_eff`` (two equations). A loader whose
   mass differs from the model then moves its poles the way the all-analog stick of
   that mass would, to first order;
4. all remaining poles at ``z = 0`` (deadbeat: the lowest coefficients of ``char``
   vanish), except, with actuator lag, one pole that the lag adds and the design
   leaves free (it stays near ``a4 = exp(-T / tau)``; the stability guard checks it).

Order 2 (``d = 2``, 5 gains: conditions 1, 2, 4) is the minimal complete design; order 4
(9 gains: 1-4) is the default. Hardware damping: any value works for the nominal design,
but the law is only stable *on its own* (a clamped stick, a stop) when the loader has
enough: about ``2 b_c`` at ``omega_c T / 2 pi = 0.2`` (:func:`check_law` refuses it otherwise);
that also keeps a case-I step's peak near the continuous 1.05 (with ``b_c`` alone the stick
flies free for ``2T`` and reaches 1.33 before any feedback can act). The 2-gain structure of the issue
(``K x[n-1] + g1 (x[n-1] - x[n-2]) + b1 v[n-1]``) places the pair but leaves a lightly
damped second pair (zeta ~ 0.1 at ``|z|`` ~ 0.89) at ``omega_c T / 2 pi = 0.2``, which is
why the command history is used here.

Fading. Scaling the law's output by a gain ``g`` while ``q`` records the force actually
applied gives ``char_g = (1 - g) z^d L' D + g char`` (``L'`` the lag factor): with all
free poles at 0 this is ``z^d`` times a convex combination of the bare stick and the
target pair, which is stable for every ``0 < g <= 1`` (the stable quadratics form a
convex set). :func:`closed_loop_poles` takes ``gain`` so this is checked, not assumed.

Everything here is pure numpy on scalars (one design at a time, ~0.3 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from loader_rt.analysis.design import PILOT_FREQUENCY_HZ, continuous_frequency_response
from loader_rt.analysis.loop import (
    ComplexArray,
    FloatArray,
    Loop,
    plant_coefficients,
    stick_mode_from_s,
    z_to_s,
)
from loader_rt.errors import AnalysisError, ConfigError, StabilityError

_poly = np.polynomial.polynomial

#: Default robustness conditions (see :func:`design_compensated`).
DEFAULT_ROBUST: tuple[str, ...] = ("mass",)
#: Smallest accepted distance of every closed-loop pole from the unit circle.
DEFAULT_MIN_MARGIN = 0.05
#: ``omega_n / omega_c`` that the mismatch margins must keep.
MARGIN_FREQUENCY_RATIO = 0.9
_MASS_STEP = 1e-6  # relative step of the mass derivative (central difference)


@dataclass(frozen=True)
class Plant:
    """The loop's fixed parts as polynomials in ``z`` (ascending coefficients)."""

    d: FloatArray
    """``(z - 1)(z - a3)``."""
    nx: FloatArray
    """``a2 z + m a1^2 - a2 a3`` (stick position per held force)."""
    nv: FloatArray
    """``a1 (z - 1)`` (stick velocity per held force)."""
    lag: FloatArray
    """``z - a4`` with actuator lag, else ``1``."""
    bob: float
    """``K1 a5`` with actuator lag, else 0 (folded into the gradient)."""


def _zoh(mass_kg: float, damping_n_s_per_m: float, step_s: float) -> tuple[float, float, float]:
    a1, a2, a3 = plant_coefficients(
        np.asarray(mass_kg, dtype=np.float64), np.asarray(damping_n_s_per_m, dtype=np.float64),
        np.asarray(step_s, dtype=np.float64))
    return float(a1), float(a2), float(a3)


def plant_polynomials(
    mass_kg: float, damping_n_s_per_m: float, period_s: float,
    bob_weight_n_per_rad: float = 0.0, gearing_rad_per_m: float = 0.0,
    actuator_lag_s: float = 0.0, sample_delay_s: float = 0.0,
) -> Plant:
    """The ZOH-exact stick (brief section 2) and the bob-weight lag as polynomials.

    ``sample_delay_s`` ``delta`` (``0 <= delta < T``): the state the computer uses at
    frame ``k`` was sampled at ``kT - delta`` (loader sample age, transport), while the
    commands still switch at the frame instants. Then ``s[k+1] = Phi(T) s[k] +
    Phi(T - delta) Gamma(delta) u[k-1] + Gamma(T - delta) u[k]``: the stick's pulse
    transfer gains a ``z^-1`` term, ``X/U = Nx / (z D)`` with ``Nx`` of degree 2.
    """
    m = mass_kg
    a1, a2, a3 = _zoh(m, damping_n_s_per_m, period_s)
    if sample_delay_s > 0:
        if not sample_delay_s < period_s:
            raise ConfigError(f"sample_delay_s must be below the period, got {sample_delay_s!r}")
        d1, d2, _ = _zoh(m, damping_n_s_per_m, sample_delay_s)
        r1, r2, r3 = _zoh(m, damping_n_s_per_m, period_s - sample_delay_s)
        ga_x, ga_v = d2 + m * r1 * d1, r3 * d1  # Phi(T - delta) Gamma(delta)
        gb_x, gb_v = r2, r1  # Gamma(T - delta)
        # adj(zI - Phi) (Gb z + Ga): x row [z - a3, m a1], v row [0, z - 1]
        nx = _add(_mul([-a3, 1.0], [ga_x, gb_x]), m * a1 * np.array([ga_v, gb_v]))
        nv = _mul([-1.0, 1.0], [ga_v, gb_v])
        d = _mul([0.0, 1.0], [a3, -1.0 - a3, 1.0])
    else:
        d = np.array([a3, -1.0 - a3, 1.0])
        nx = np.array([m * a1 * a1 - a2 * a3, a2])
        nv = np.array([-a1, a1])
    if actuator_lag_s > 0:
        a4 = math.exp(-period_s / actuator_lag_s)
        lag = np.array([-a4, 1.0])
        bob = bob_weight_n_per_rad * gearing_rad_per_m * (1.0 - a4)
    else:
        lag, bob = np.array([1.0]), 0.0
    return Plant(d=d, nx=nx, nv=nv, lag=lag, bob=bob)


def _add(*polys: FloatArray) -> FloatArray:
    n = max(len(p) for p in polys)
    out = np.zeros(n, dtype=np.complex128 if any(np.iscomplexobj(p) for p in polys) else float)
    for p in polys:
        out[: len(p)] += p
    return out


def _mul(*polys: Any) -> FloatArray:
    out = np.array([1.0])
    for p in polys:
        out = _poly.polymul(out, np.atleast_1d(p))
    return out


def _split(theta: FloatArray, order: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(den, nx, nv)`` ascending coefficients from ``theta = (alpha, beta, e)``."""
    alpha, beta, e = theta[:order], theta[order], theta[order + 1:]
    den = np.concatenate([e[::-1], [1.0]])
    nx = alpha[::-1].copy()
    nv = np.zeros(order)
    nv[order - 1] = beta
    return den, nx, nv


def characteristic(theta: FloatArray, order: int, plant: Plant, gain: float = 1.0) -> FloatArray:
    """Closed-loop characteristic polynomial (ascending) for gains ``theta``.

    ``gain`` scales the applied force while ``q`` records it (a fade): the
    denominator's history terms and the numerators are scaled together.
    """
    den, nx, nv = _split(theta, order)
    den_g = den * gain
    den_g[-1] = 1.0
    return _add(
        _mul(den_g, plant.lag, plant.d),
        gain * _mul(_add(_mul(nx, plant.lag), plant.bob * den), plant.nx),
        gain * _mul(nv, plant.lag, plant.nv),
    )


def _affine(order: int, plant: Plant) -> tuple[FloatArray, FloatArray]:
    """``char(theta) = base + cols @ theta``: (base, cols) with cols[:, i] per gain.

    Written out from :func:`characteristic` (a shift by ``z^k`` is an index offset):
    ``base = z^d (L D + bob Nx)``, the column of ``alpha_i`` is ``z^(d-i) L Nx``, of
    ``beta`` ``z^(d-1) L Nv`` and of ``e_i`` ``z^(d-i) (L D + bob Nx)``.
    """
    d = order
    ld = _add(_mul(plant.lag, plant.d), plant.bob * plant.nx)
    lnx = _mul(plant.lag, plant.nx)
    lnv = _mul(plant.lag, plant.nv)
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


def target_pole_s(mass_kg: float, gradient_n_per_m: float, zeta: float) -> complex:
    """The continuous stick pole ``omega_c (-zeta + j sqrt(1 - zeta^2))`` (upper half).

    For ``zeta >= 1`` the slower real pole of ``m s^2 + 2 zeta omega_c m s + K``.
    """
    wc = math.sqrt(gradient_n_per_m / mass_kg)
    if zeta < 1.0:
        return complex(-zeta * wc, wc * math.sqrt(1.0 - zeta * zeta))
    return complex(-wc * (zeta - math.sqrt(zeta * zeta - 1.0)), 0.0)


@dataclass(frozen=True)
class CompensatedDesign:
    """A compensated-mode design for one operating point (scalars).

    ``alpha``, ``beta``, ``e`` are the gains of the law (module docstring);
    ``gradient_n_per_m`` the gradient the compensator renders statically (``K``, or
    ``K + K1 K2`` when the bob weight is folded in: no actuator lag).
    """

    order: int
    alpha: tuple[float, ...]
    beta: float
    e: tuple[float, ...]
    gradient_n_per_m: float
    k_effective_n_per_m: float
    mass_kg: float
    hardware_damping_n_s_per_m: float
    period_s: float
    zeta: float
    bob_weight_n_per_rad: float
    gearing_rad_per_m: float
    actuator_lag_s: float
    target_pole_z: complex
    robust: tuple[str, ...]
    sample_delay_s: float = 0.0
    """Age of the state sample at the frame instant (see :func:`plant_polynomials`)."""

    @property
    def omega_c_rad_per_s(self) -> float:
        """``sqrt((K + K1 K2) / m)``."""
        return math.sqrt(self.k_effective_n_per_m / self.mass_kg)

    @property
    def theta(self) -> FloatArray:
        """All gains as one vector ``(alpha, beta, e)``."""
        return np.array([*self.alpha, self.beta, *self.e])

    @property
    def b_continuous_n_s_per_m(self) -> float:
        """``2 zeta sqrt((K + K1 K2) m)``: the all-analog loop's damping for ``zeta``."""
        return 2.0 * self.zeta * math.sqrt(self.k_effective_n_per_m * self.mass_kg)

    def plant(self, mass_kg: float | None = None,
              damping_n_s_per_m: float | None = None) -> Plant:
        """The loop's plant, by default the modelled one, else a mismatched one."""
        return plant_polynomials(
            self.mass_kg if mass_kg is None else mass_kg,
            self.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m,
            self.period_s, self.bob_weight_n_per_rad, self.gearing_rad_per_m,
            self.actuator_lag_s, self.sample_delay_s)


def default_order(robust: tuple[str, ...], sample_delay_s: float = 0.0) -> int:
    """Order for ``R = len(robust)`` sensitivity conditions: ``3 + 2 R`` conditions plus
    ``d`` poles at 0 equal the ``2 d + 1`` gains, so ``d = 2 + 2 R`` (one more with a sample
    age, whose extra ``z^-1`` adds a pole to place).

    (Placing the lag pole too, at 0 or at the all-analog loop's real pole, with one more
    order, was tried: it makes the law strongly unstable on its own and shrinks every
    margin to a few per cent, so the lag pole is left free.)"""
    return 2 + 2 * len(robust) + (1 if sample_delay_s > 0 else 0)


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
    if loop.shape != ():
        raise ConfigError("design_compensated takes one parameter set (a scalar Loop)")
    if tuple(robust) not in ((), ("mass",)):
        raise ConfigError(f"robust must be () or ('mass',), got {robust!r}")
    if not (0 < zeta < 2):
        raise ConfigError(f"zeta must be in (0, 2), got {zeta!r}")
    m, b, t = float(loop.mass), float(loop.b), float(loop.period)
    k1, k2, tau = float(loop.k1), float(loop.k2), float(loop.tau)
    if order is None:
        order = default_order(robust, sample_delay_s)
    if not (2 <= order <= 12):
        raise ConfigError(f"order must be in 2 .. 12, got {order!r}")
    k_eff = float(loop.k_total)
    k_x = float(loop.k) if tau > 0 else k_eff
    dly = float(sample_delay_s)
    plant = plant_polynomials(m, b, t, k1, k2, tau, dly)
    base, cols = _affine(order, plant)
    n = 2 * order + 1
    s_c = target_pole_s(m, k_eff, zeta)
    if s_c.imag * t >= 0.99 * math.pi:
        raise StabilityError(
            f"compensated design refused at T = {t:g} s: the target damped frequency "
            f"{s_c.imag:.4g} rad/s is beyond the Nyquist frequency {math.pi / t:.4g} rad/s "
            "(a sampled loop cannot have it; shorten the period)")
    p = complex(np.exp(s_c * t))
    rows: list[npt.NDArray[np.float64]] = []
    rhs: list[float] = []

    def add_complex(row: npt.NDArray[np.complex128], value: complex) -> None:
        rows.extend([row.real, row.imag])
        rhs.extend([-value.real, -value.imag])

    add_complex(*_rows_at(cols, base, p))
    # static stiffness: sum(alpha) = K_x (1 + sum(e))
    rows.append(np.r_[np.ones(order), 0.0, -k_x * np.ones(order)])
    rhs.append(k_x)
    b_c = 2.0 * zeta * math.sqrt(k_eff * m)
    for _name in robust:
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
        dcols = (_pad(cols_hi, size) - _pad(cols_lo, size)) / (2.0 * h)
        dbase = (_add(base_hi, np.zeros(size)) - _add(base_lo, np.zeros(size))) / (2.0 * h)
        r_m, v_m = _rows_at(dcols, dbase, p)
        r_z, v_z = _rows_at(_pad(cols, size), _add(base, np.zeros(size)), p, deriv=1)
        add_complex(r_m + dp * r_z, v_m + dp * v_z)
    n_zero = n - len(rows)
    if n_zero < 0 or n_zero > len(base) - 3:
        raise ConfigError(f"order {order} does not fit {len(robust)} robustness conditions "
                          f"(use order {default_order(tuple(robust), sample_delay_s)})")
    for j in range(n_zero):  # lowest coefficients vanish: n_zero poles at z = 0
        rows.append(cols[j])
        rhs.append(-float(base[j]))
    a = np.array(rows)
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
    theta = np.linalg.solve(a, np.array(rhs) / a_rows) / scale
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


def law_poles(des: CompensatedDesign) -> ComplexArray:
    """Poles of the law itself (roots of ``den``): its dynamics when the stick does not
    move (held rigidly, at a stop, loader passive)."""
    out: ComplexArray = np.roots([1.0, *des.e]).astype(np.complex128)
    return out


def check_law(des: CompensatedDesign) -> None:
    """Refuse a law that is unstable on its own (``StabilityError``, one line): with the
    stick clamped (a stop, a rigid grip) its command would run away to the force limit.
    More hardware damping makes the law gentler (about ``2 b_c`` at ``omega_c T / 2 pi =
    0.2``)."""
    radius = float(np.max(np.abs(law_poles(des))))
    if radius < 1.0:
        return
    raise StabilityError(
        f"compensated law refused at T = {des.period_s:g} s: the law itself is unstable "
        f"(pole at |z| = {radius:.3f}), so a clamped stick or a stop would run the command "
        f"to the force limit; the hardware damping {des.hardware_damping_n_s_per_m:.1f} N s/m "
        f"is outside the range where it is (about 1 to 2 b_c, b_c = "
        f"{des.b_continuous_n_s_per_m:.1f} N s/m: more at slower frames, less at faster)")


def _pad(cols: FloatArray, size: int) -> FloatArray:
    out = np.zeros((size, cols.shape[1]))
    out[: cols.shape[0]] = cols
    return out


def closed_loop_poles(
    des: CompensatedDesign, *, mass_kg: float | None = None,
    damping_n_s_per_m: float | None = None, gain: float = 1.0,
) -> ComplexArray:
    """Every closed-loop z-pole of the design on a (possibly mismatched) plant.

    The deadbeat poles come out exactly at 0 (the vanishing low coefficients are
    stripped before the roots are taken, so they are not smeared by rounding).
    """
    c = characteristic(des.theta, des.order, des.plant(mass_kg, damping_n_s_per_m), gain)
    c = np.real_if_close(c).astype(float)
    scale = np.max(np.abs(c))
    zeros = 0
    while zeros < len(c) - 1 and abs(c[zeros]) < 1e-11 * scale:
        zeros += 1
    roots = _poly.polyroots(c[zeros:]) if len(c) - zeros > 1 else np.array([])
    out: ComplexArray = np.concatenate([roots.astype(np.complex128),
                                        np.zeros(zeros, dtype=np.complex128)])
    return out[np.argsort(-np.abs(out), kind="stable")]


@dataclass(frozen=True)
class StickMode:
    """Dominant mode of a compensated loop (scalars)."""

    omega_n_rad_per_s: float
    zeta: float
    spectral_radius: float
    pole_s: complex = complex("nan")


def _mode_of(pole: complex, radius: float) -> StickMode:
    wn = abs(pole)
    return StickMode(wn, -pole.real / wn if wn > 0 else math.nan, radius, pole)


def stick_mode(des: CompensatedDesign, *, mass_kg: float | None = None,
               damping_n_s_per_m: float | None = None, gain: float = 1.0,
               near_s: complex | None = None) -> StickMode:
    """The stick mode and the spectral radius of a (possibly mismatched) loop.

    Without ``near_s``: the slowest oscillatory pair (the rule of
    :func:`~loader_rt.analysis.loop.stick_mode_from_s`). With ``near_s``: the upper-half
    s-plane pole nearest to it, which is how :func:`tracked_mode` follows the designed
    pair by continuation. (Under mismatch the deadbeat poles can split into a new,
    well-damped and slower pair that the generic rule would take for the stick.)
    """
    poles = closed_loop_poles(des, mass_kg=mass_kg, damping_n_s_per_m=damping_n_s_per_m,
                              gain=gain)
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = z_to_s(poles, des.period_s)
    if near_s is not None:
        cand = s[np.isfinite(s) & (s.imag >= 0)]
        if cand.size == 0:
            return StickMode(math.nan, math.nan, radius)
        return _mode_of(complex(cand[np.argmin(np.abs(cand - near_s))]), radius)
    mode = stick_mode_from_s(s, nyquist_rad_per_s=math.pi / des.period_s)
    return StickMode(float(mode.omega_n_rad_per_s), float(mode.zeta), radius,
                     complex(mode.pole_s))


def target_s(des: CompensatedDesign) -> complex:
    """The designed pair in the s plane (upper half)."""
    return complex(np.log(des.target_pole_z) / des.period_s)


def tracked_mode(des: CompensatedDesign, *, mass_factor: float = 1.0,
                 damping_factor: float = 1.0, steps: int = 40) -> StickMode:
    """The designed pair followed by continuation from the nominal plant to the
    mismatched one (``mass_factor``, ``damping_factor`` on the modelled values)."""
    pole = target_s(des)
    mode = stick_mode(des, near_s=pole)
    for i in range(1, steps + 1):
        f = i / steps
        mode = stick_mode(des, mass_kg=des.mass_kg * mass_factor ** f,
                          damping_n_s_per_m=des.hardware_damping_n_s_per_m
                          * (1.0 + (damping_factor - 1.0) * f), near_s=pole)
        pole = mode.pole_s
    return mode


def characteristic_order(des: CompensatedDesign) -> int:
    """Degree of the closed-loop characteristic polynomial: the ARX order at which a
    frame-rate step response of this loop is exact (``order + 2``, + 1 with lag)."""
    return (des.order + 2 + (1 if des.actuator_lag_s > 0 else 0)
            + (1 if des.sample_delay_s > 0 else 0))


def fit_pair(y: Any, des: CompensatedDesign) -> StickMode:
    """Identify the designed pair from a frame-rate step response ``y`` (any scale,
    samples ``T`` apart, starting at the step): least-squares ARX fit
    ``y[k] = sum a_i y[k-i] + c`` of :func:`characteristic_order`, then the root nearest
    the designed pair (under mismatch the generic 'slowest oscillatory pair' rule can pick
    a damped pair made of the deadbeat and lag poles, see :func:`stick_mode`).
    Spectral radius of the fitted roots in ``spectral_radius``."""
    v = np.asarray(y, dtype=np.float64)
    order = characteristic_order(des)
    if v.size < 3 * order + 2:
        raise AnalysisError(f"need at least {3 * order + 2} samples to fit order {order}")
    cols = [v[order - i - 1: v.size - i - 1] for i in range(order)]
    a = np.column_stack([*cols, np.ones(v.size - order)])
    coef, *_ = np.linalg.lstsq(a, v[order:], rcond=None)
    roots = np.roots(np.concatenate([[1.0], -coef[:order]]))
    radius = float(np.max(np.abs(roots)))
    target = des.target_pole_z
    upper = roots[roots.imag >= 0]
    z = complex(upper[np.argmin(np.abs(upper - target))])
    if abs(z) < 1e-12:
        return StickMode(math.nan, math.nan, radius)
    return _mode_of(complex(np.log(z) / des.period_s), radius)


def margin_threshold(des: CompensatedDesign, min_margin: float = DEFAULT_MIN_MARGIN) -> float:
    """Largest accepted pole magnitude: ``1 - min_margin``, but never below the placed
    pair's own ``|p|`` or the actuator lag's ``a4 = exp(-T / tau)`` (at short periods the
    continuous poles themselves map close to the unit circle: they are the target)."""
    a4 = math.exp(-des.period_s / des.actuator_lag_s) if des.actuator_lag_s > 0 else 0.0
    return max(1.0 - min_margin, abs(des.target_pole_z) + 1e-9, a4 + 1e-9)


def check_margin(des: CompensatedDesign, min_margin: float = DEFAULT_MIN_MARGIN) -> None:
    """Refuse a design with a pole closer than ``min_margin`` to the unit circle
    (see :func:`margin_threshold`).

    Raises ``StabilityError`` with a one-line message naming the cause.
    """
    poles = closed_loop_poles(des)
    radius = float(np.max(np.abs(poles)))
    limit = margin_threshold(des, min_margin)
    if radius <= limit:
        return
    x = des.omega_c_rad_per_s * des.period_s / (2 * math.pi)
    worst = poles[0]
    if des.actuator_lag_s > 0 and abs(worst.imag) < 1e-9:
        cause = (f"the bob-weight actuator-lag pole (tau = {des.actuator_lag_s:g} s) is not "
                 "placed by the design and ends there")
    else:
        cause = "the frame period is too long for this gradient and mass"
    raise StabilityError(
        f"compensated design refused at T = {des.period_s:g} s, omega_c T / 2 pi = {x:.3f}: "
        f"closed-loop pole at |z| = {radius:.3f} leaves margin {1 - radius:.3f} "
        f"(needs |z| <= {limit:.3f}); {cause} (use a shorter period or gradient mode)")


# --------------------------------------------------------------------------- responses


def frequency_response(des: CompensatedDesign, frequency_hz: Any, *,
                       mass_kg: float | None = None,
                       damping_n_s_per_m: float | None = None) -> ComplexArray:
    """Fundamental-harmonic ``X / F`` [m/N] of the hybrid loop under the compensated law.

    Same derivation as :func:`~loader_rt.analysis.design.sampled_frequency_response`
    (a sinusoid has no alias content, so the samples of the open-loop response are
    exact), with the law's ``D_x = nx / den + K1 a5 / (z - a4)`` and ``D_v = nv / den``.
    """
    m = des.mass_kg if mass_kg is None else mass_kg
    b = des.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m
    plant = des.plant(m, b)
    den, nx, nv = _split(des.theta, des.order)
    w = 2.0 * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    s = 1j * w
    t = des.period_s
    z = np.exp(s * t)
    g = 1.0 / (m * s * s + b * s)
    h0_over_t = (1.0 - 1.0 / z) / (s * t)
    dz = _poly.polyval(z, plant.d)
    p_x = _poly.polyval(z, plant.nx) / dz
    p_v = _poly.polyval(z, plant.nv) / dz
    d_x = _poly.polyval(z, nx) / _poly.polyval(z, den) + plant.bob / _poly.polyval(z, plant.lag)
    d_v = _poly.polyval(z, nv) / _poly.polyval(z, den)
    # samples taken delta before the frame instants see the sinusoid e^{-j w delta} earlier
    early = np.exp(-s * des.sample_delay_s)
    closed = g * (1.0 - h0_over_t * (d_x + s * d_v) * g * early
                  / (1.0 + d_x * p_x + d_v * p_v))
    out: ComplexArray = np.asarray(closed, dtype=np.complex128)
    return out


def continuous_reference(des: CompensatedDesign) -> Loop:
    """The all-analog loop the design aims at: ``b = b_c``, same gradient, bob weight, lag."""
    k = des.k_effective_n_per_m - des.bob_weight_n_per_rad * des.gearing_rad_per_m
    return Loop(des.mass_kg, des.b_continuous_n_s_per_m, k, des.period_s,
                bob_weight_n_per_rad=des.bob_weight_n_per_rad,
                gearing_rad_per_m=des.gearing_rad_per_m, actuator_lag_s=des.actuator_lag_s)


def step_response(des: CompensatedDesign, n_samples: int, *, mass_kg: float | None = None,
                  damping_n_s_per_m: float | None = None,
                  initial_state: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Unit-step response (case I by default) at the sampling instants, normalised by
    the static position ``1 / (K + K1 K2)``: the brief's recursion (section 2) with the
    compensated law in place of ``u[n]``'s feedback. ``initial_state`` ``(x[0], x'[0])``
    gives case II (see :func:`~loader_rt.analysis.step.async_initial_state`).

    With ``des.sample_delay_s = delta`` sample ``n`` is taken at ``nT - delta`` (the step
    still arrives at the frame instant 0): each frame is integrated exactly in two parts,
    ``delta`` under the previous command, then ``T - delta`` under the new one."""
    if n_samples < 1:
        raise ConfigError(f"n_samples must be at least 1, got {n_samples}")
    m = des.mass_kg if mass_kg is None else mass_kg
    b = des.hardware_damping_n_s_per_m if damping_n_s_per_m is None else damping_n_s_per_m
    dly = des.sample_delay_s
    a1, a2, a3 = _zoh(m, b, des.period_s - dly)
    if dly > 0:
        b1_, b2_, b3_ = _zoh(m, b, dly)
    d = des.order
    alpha, beta, e = des.alpha, des.beta, des.e
    lag = des.actuator_lag_s > 0
    a4 = math.exp(-des.period_s / des.actuator_lag_s) if lag else 0.0
    a5 = des.gearing_rad_per_m * (1.0 - a4)
    k1 = des.bob_weight_n_per_rad if lag else 0.0
    xs = [0.0] * d  # x[n-1], x[n-2], ...
    qs = [0.0] * d  # q[n-1], q[n-2], ...
    x, v = initial_state
    v_prev, delta_e, f_prev = 0.0, 0.0, 0.0
    out = np.empty(n_samples)
    with np.errstate(over="ignore", invalid="ignore"):
        for n in range(n_samples):
            out[n] = x
            delta_e = a4 * delta_e + a5 * xs[0]
            q = sum(alpha[i] * xs[i] for i in range(d)) + beta * v_prev - sum(
                e[i] * qs[i] for i in range(d))
            f = q + k1 * delta_e
            xs = [x, *xs[:-1]]
            qs = [q, *qs[:-1]]
            v_prev = v
            if dly > 0:  # [nT - delta, nT): previous command, pilot from t = 0 on
                u = (1.0 if n > 0 else 0.0) - f_prev
                x, v = x + m * b1_ * v + b2_ * u, b3_ * v + b1_ * u
            u = 1.0 - f
            x, v = x + m * a1 * v + a2 * u, a3 * v + a1 * u
            f_prev = f
    position: FloatArray = out * des.k_effective_n_per_m
    return position


# --------------------------------------------------------------------------- summary


@dataclass(frozen=True)
class Margins:
    """Mismatch range (factors on the modelled value) that keeps the loop stable
    (``stable_*``) and also ``omega_n / omega_c >= 0.9`` (``ratio_*``) for the designed
    pair followed by continuation, with ``omega_c`` that of the all-analog stick with
    the *true* mass (a heavier stick is slower even when all-analog)."""

    mass_stable: tuple[float, float]
    mass_ratio: tuple[float, float]
    damping_stable: tuple[float, float]
    damping_ratio: tuple[float, float]
    fade_gain_stable_from: float
    """Smallest fade gain ``g`` such that every gain in ``[g, 1]`` is stable."""


_GRID = 60
_REFINE = 14


def _scan(des: CompensatedDesign, kind: str, limit: float, need_ratio: bool) -> float:
    """Factor (from 1 towards ``limit``) where the criterion first fails, following the
    designed pair along a geometric (mass) or linear (damping, gain) grid."""
    def at(f: float, near: complex) -> tuple[bool, complex]:
        if kind == "mass":
            mode = stick_mode(des, mass_kg=des.mass_kg * f, near_s=near)
            wc = math.sqrt(des.k_effective_n_per_m / (des.mass_kg * f))
        elif kind == "damping":
            mode = stick_mode(des, damping_n_s_per_m=des.hardware_damping_n_s_per_m * f,
                              near_s=near)
            wc = des.omega_c_rad_per_s
        else:
            mode = stick_mode(des, gain=f, near_s=near)
            wc = des.omega_c_rad_per_s
        ok = mode.spectral_radius < 1.0
        if need_ratio:
            ok = ok and mode.omega_n_rad_per_s / wc >= MARGIN_FREQUENCY_RATIO
        return ok, mode.pole_s

    def grid(i: int) -> float:
        if kind == "mass":
            return float(limit ** (i / _GRID))
        return 1.0 + (limit - 1.0) * i / _GRID

    near = target_s(des)
    ok, near = at(1.0, near)
    if not ok:
        return math.nan
    good = 1.0
    for i in range(1, _GRID + 1):
        f = grid(i)
        ok, pole = at(f, near)
        if not ok:
            bad = f
            break
        good, near = f, pole
    else:
        return limit
    for _ in range(_REFINE):
        mid = 0.5 * (good + bad)
        ok, pole = at(mid, near)
        if ok:
            good, near = mid, pole
        else:
            bad = mid
    return good


def margins(des: CompensatedDesign) -> Margins:
    """Mass and hardware-damping mismatch margins and the fade-gain range."""
    return Margins(
        mass_stable=(_scan(des, "mass", 0.25, False), _scan(des, "mass", 4.0, False)),
        mass_ratio=(_scan(des, "mass", 0.25, True), _scan(des, "mass", 4.0, True)),
        damping_stable=(_scan(des, "damping", 0.0, False), _scan(des, "damping", 5.0, False)),
        damping_ratio=(_scan(des, "damping", 0.0, True), _scan(des, "damping", 5.0, True)),
        fade_gain_stable_from=_scan(des, "gain", 0.0, False),
    )


def summary(des: CompensatedDesign, *, frequency_hz: float = PILOT_FREQUENCY_HZ,
            with_margins: bool = True) -> dict[str, Any]:
    """Everything ``analyze design --mode compensated`` reports, JSON-ready."""
    poles = closed_loop_poles(des)
    mode = stick_mode(des)
    wc = des.omega_c_rad_per_s
    ref = continuous_reference(des)
    xs = complex(frequency_response(des, frequency_hz))
    xc = complex(continuous_frequency_response(ref, frequency_hz))
    out: dict[str, Any] = {
        "mode": "compensated",
        "order": des.order,
        "gains": {"alpha": list(des.alpha), "beta": des.beta, "e": list(des.e)},
        "gradient_rendered_n_per_m": des.gradient_n_per_m,
        "hardware_damping_n_s_per_m": des.hardware_damping_n_s_per_m,
        "b_continuous": des.b_continuous_n_s_per_m,
        "damping_ratio": des.hardware_damping_n_s_per_m / des.b_continuous_n_s_per_m,
        "omega_c": wc,
        "omega_n": mode.omega_n_rad_per_s,
        "zeta_poles": mode.zeta,
        "frequency_ratio": mode.omega_n_rad_per_s / wc,
        "spectral_radius": mode.spectral_radius,
        "poles": [{"re": float(p.real), "im": float(p.imag), "abs": float(abs(p))}
                  for p in poles],
        "target_pole": {"re": des.target_pole_z.real, "im": des.target_pole_z.imag,
                        "abs": abs(des.target_pole_z)},
        "phase_lag_deg_1hz": float(np.degrees(np.angle(xc / xs))),
        "stiffness_error_1hz": abs(xc) / abs(xs) - 1.0,
        "omega_c_t_over_2pi": wc * des.period_s / (2 * math.pi),
        "period_s": des.period_s,
        "sample_delay_s": des.sample_delay_s,
        "mass_kg": des.mass_kg,
    }
    if with_margins:
        mg = margins(des)
        out["margins"] = {
            "mass_factor_stable": list(mg.mass_stable),
            "mass_factor_ratio_0.9": list(mg.mass_ratio),
            "damping_factor_stable": list(mg.damping_stable),
            "damping_factor_ratio_0.9": list(mg.damping_ratio),
            "fade_gain_stable_from": mg.fade_gain_stable_from,
        }
    return out
