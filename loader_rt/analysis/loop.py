"""The sampled control-loading loop of the brief (section 1 and 2) as arrays.

A :class:`Loop` holds one or many parameter sets (numpy broadcasting), so a
whole design chart is one call. Everything here is pure numpy.

The loop: the stick ``m x'' + b x' = F_s - f`` is continuous; the digital
computer samples ``x`` and ``x'`` every ``T`` and outputs through a
zero-order hold, one iteration later, the feedback force

    f[n] = K x[n-1] + b1 x'[n-1] + K1 delta_e[n],
    delta_e[n] = a4 delta_e[n-1] + a5 x[n-1]

(the brief's recursion, section 2). ``delta_e`` is the ZOH-exact discrete
form of the actuator lag ``K2 / (tau s + 1)``; ``tau = 0`` gives
``delta_e[n] = K2 x[n-1]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from loader_rt.errors import ConfigError

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: Closed-loop state ``[x[n], x'[n], x[n-1], x'[n-1], delta_e[n]]``.
STATE_SIZE = 5

_FIELDS = (
    "mass_kg",
    "damping_n_s_per_m",
    "gradient_n_per_m",
    "period_s",
    "software_damping_n_s_per_m",
    "bob_weight_n_per_rad",
    "gearing_rad_per_m",
    "actuator_lag_s",
)


@dataclass(frozen=True)
class Loop:
    """Parameters of the sampled loop; every field broadcasts against the others.

    Parameters
    ----------
    mass_kg
        Stick mass ``m`` (> 0).
    damping_n_s_per_m
        Hardware (analog) damping ``b`` (>= 0).
    gradient_n_per_m
        Spring gradient ``K`` computed digitally.
    period_s
        Sample period ``T`` of the digital computer (> 0).
    software_damping_n_s_per_m
        Digitally computed damping ``b1`` (fed back from the sampled ``x'``).
    bob_weight_n_per_rad
        ``K1 = K_b C2``, the dynamic bob-weight gain on ``delta_e``.
    gearing_rad_per_m
        Elevator gearing ``K2``.
    actuator_lag_s
        Elevator actuator lag ``tau`` (>= 0; 0 means no lag).

    After construction every field is a float64 array of the common
    broadcast shape :attr:`shape`. ``K + K1 K2`` must be positive (the
    static position ``1 / (K + K1 K2)`` normalises the step response).
    """

    mass_kg: Any
    damping_n_s_per_m: Any
    gradient_n_per_m: Any
    period_s: Any
    software_damping_n_s_per_m: Any = 0.0
    bob_weight_n_per_rad: Any = 0.0
    gearing_rad_per_m: Any = 0.0
    actuator_lag_s: Any = 0.0

    def __post_init__(self) -> None:
        arrays = [np.asarray(getattr(self, name), dtype=np.float64) for name in _FIELDS]
        try:
            arrays = list(np.broadcast_arrays(*arrays))
        except ValueError as err:
            raise ConfigError(f"loop parameters do not broadcast together: {err}") from None
        for name, arr in zip(_FIELDS, arrays, strict=True):
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"{name} must be finite")
            object.__setattr__(self, name, arr)
        checks = (
            ("mass_kg", self.mass > 0, "positive"),
            ("period_s", self.period > 0, "positive"),
            ("actuator_lag_s", self.tau >= 0, ">= 0"),
            ("damping_n_s_per_m", self.b >= 0, ">= 0"),
        )
        for name, ok, what in checks:
            if not np.all(ok):
                raise ConfigError(f"{name} must be {what}")
        if not np.all(self.k_total > 0):
            raise ConfigError(
                "gradient_n_per_m + bob_weight_n_per_rad * gearing_rad_per_m must be positive"
            )

    # Short aliases for the formulas (the paper's symbols).
    @property
    def mass(self) -> FloatArray:
        """``m`` [kg]."""
        return self.mass_kg  # type: ignore[no-any-return]

    @property
    def b(self) -> FloatArray:
        """Hardware damping ``b`` [N s/m]."""
        return self.damping_n_s_per_m  # type: ignore[no-any-return]

    @property
    def k(self) -> FloatArray:
        """Gradient ``K`` [N/m]."""
        return self.gradient_n_per_m  # type: ignore[no-any-return]

    @property
    def period(self) -> FloatArray:
        """Sample period ``T`` [s]."""
        return self.period_s  # type: ignore[no-any-return]

    @property
    def b1(self) -> FloatArray:
        """Software damping ``b1`` [N s/m]."""
        return self.software_damping_n_s_per_m  # type: ignore[no-any-return]

    @property
    def k1(self) -> FloatArray:
        """Bob-weight gain ``K1`` [N/rad]."""
        return self.bob_weight_n_per_rad  # type: ignore[no-any-return]

    @property
    def k2(self) -> FloatArray:
        """Gearing ``K2`` [rad/m]."""
        return self.gearing_rad_per_m  # type: ignore[no-any-return]

    @property
    def tau(self) -> FloatArray:
        """Actuator lag ``tau`` [s]."""
        return self.actuator_lag_s  # type: ignore[no-any-return]

    @property
    def shape(self) -> tuple[int, ...]:
        """Common broadcast shape of the parameter sets."""
        return tuple(self.mass.shape)

    @property
    def k_total(self) -> FloatArray:
        """Static stiffness ``K + K1 K2`` [N/m]."""
        return self.k + self.k1 * self.k2

    @property
    def omega_c_rad_per_s(self) -> FloatArray:
        """Continuous natural frequency ``sqrt((K + K1 K2) / m)`` (brief section 3)."""
        return np.sqrt(self.k_total / self.mass)

    @property
    def static_position_m_per_n(self) -> FloatArray:
        """Static position per unit force ``1 / (K + K1 K2)``."""
        return 1.0 / self.k_total

    def replace(self, **changes: Any) -> Loop:
        """A copy with some fields changed (re-broadcast and re-validated)."""
        return dataclasses.replace(self, **changes)

    def __getitem__(self, index: Any) -> Loop:
        """The parameter sets at ``index`` (numpy indexing on the broadcast shape)."""
        return Loop(**{name: getattr(self, name)[index] for name in _FIELDS})


def _phi1(x: FloatArray) -> FloatArray:
    """``(1 - exp(-x)) / x``, exact at and near 0."""
    small = np.abs(x) < 1e-8
    safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x / 2.0, -np.expm1(-safe) / safe)


def _phi2(x: FloatArray) -> FloatArray:
    """``(x - 1 + exp(-x)) / x**2``, by series near 0 (the direct form cancels)."""
    small = np.abs(x) < 1e-3
    safe = np.where(small, 1.0, x)
    direct = (safe + np.expm1(-safe)) / (safe * safe)
    series = 0.5 - x / 6.0 + x * x / 24.0 - x**3 / 120.0
    return np.where(small, series, direct)


@dataclass(frozen=True)
class Coefficients:
    """The brief's ``a1 .. a5`` (section 2), as arrays of the loop's shape."""

    a1: FloatArray
    a2: FloatArray
    a3: FloatArray
    a4: FloatArray
    a5: FloatArray


def plant_coefficients(
    mass_kg: FloatArray, damping_n_s_per_m: FloatArray, step_s: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ZOH-exact step of ``m x'' + b x' = u`` over ``step_s``: ``(a1, a2, a3)``.

    ``x(h) = x + m a1 x' + a2 u`` and ``x'(h) = a3 x' + a1 u`` with
    ``a3 = exp(-b h / m)``, ``a1 = (1 - a3) / b``, ``a2 = (h - m a1) / b``
    (brief section 2), evaluated so that ``b -> 0`` is exact too.
    """
    x = damping_n_s_per_m * step_s / mass_kg
    a3 = np.exp(-x)
    a1 = step_s / mass_kg * _phi1(x)
    a2 = step_s * step_s / mass_kg * _phi2(x)
    return a1, a2, a3


def lag_coefficients(period_s: Any, actuator_lag_s: Any, gearing_rad_per_m: Any
                     ) -> tuple[FloatArray, FloatArray]:
    """The elevator actuator lag's ``(a4, a5)`` of brief section 2: ``a4 = exp(-T / tau)``,
    ``a5 = K2 (1 - a4)`` (``tau = 0``: no lag, ``a4 = 0``, ``a5 = K2``), so that
    ``delta_e[n] = a4 delta_e[n-1] + a5 x[n-1]`` is the ZOH-exact ``K2 / (tau s + 1)``.

    The one definition: the analysis loop, the compensated design and the feel computer
    all take it from here. Broadcasts over arrays (float64 arrays out; ``float()`` them
    for one parameter set).
    """
    period = np.asarray(period_s, dtype=np.float64)
    tau = np.asarray(actuator_lag_s, dtype=np.float64)
    lagged = tau > 0
    a4 = np.where(lagged, np.exp(-period / np.where(lagged, tau, 1.0)), 0.0)
    a5 = gearing_rad_per_m * (1.0 - a4)
    return a4, a5


def coefficients(loop: Loop) -> Coefficients:
    """The recursion coefficients ``a1 .. a5`` of brief section 2."""
    a1, a2, a3 = plant_coefficients(loop.mass, loop.b, loop.period)
    a4, a5 = lag_coefficients(loop.period, loop.tau, loop.k2)
    return Coefficients(a1=a1, a2=a2, a3=a3, a4=a4, a5=a5)


def closed_loop_matrix(loop: Loop) -> FloatArray:
    """State matrix ``A`` of the closed sampled loop, shape ``loop.shape + (5, 5)``.

    State ``z[n] = [x[n], x'[n], x[n-1], x'[n-1], delta_e[n]]``; the recursion
    of brief section 2 is ``z[n+1] = A z[n] + B`` for a unit step force, with
    ``u[n] = 1 - K z2 - b1 z3 - K1 z4``.
    """
    c = coefficients(loop)
    m = loop.mass
    a = np.zeros((*loop.shape, STATE_SIZE, STATE_SIZE))
    a[..., 0, 0] = 1.0
    a[..., 0, 1] = m * c.a1
    a[..., 0, 2] = -c.a2 * loop.k
    a[..., 0, 3] = -c.a2 * loop.b1
    a[..., 0, 4] = -c.a2 * loop.k1
    a[..., 1, 1] = c.a3
    a[..., 1, 2] = -c.a1 * loop.k
    a[..., 1, 3] = -c.a1 * loop.b1
    a[..., 1, 4] = -c.a1 * loop.k1
    a[..., 2, 0] = 1.0
    a[..., 3, 1] = 1.0
    a[..., 4, 0] = c.a5
    a[..., 4, 4] = c.a4
    return a


def closed_loop_poles(loop: Loop) -> ComplexArray:
    """Eigenvalues (z-plane) of :func:`closed_loop_matrix`, shape ``loop.shape + (5,)``."""
    poles: ComplexArray = np.linalg.eigvals(closed_loop_matrix(loop)).astype(np.complex128)
    return poles


def spectral_radius(loop: Loop) -> FloatArray:
    """Largest closed-loop pole magnitude; the loop is stable when it is below 1."""
    radius: FloatArray = np.max(np.abs(closed_loop_poles(loop)), axis=-1)
    return radius


def is_stable(loop: Loop, *, margin: float = 1e-9) -> npt.NDArray[np.bool_]:
    """``True`` where every closed-loop pole lies inside the unit circle (by eigenvalues)."""
    stable: npt.NDArray[np.bool_] = spectral_radius(loop) < 1.0 - margin
    return stable


def continuous_matrix(loop: Loop) -> tuple[FloatArray, FloatArray]:
    """The all-analog loop as ``x' = A x + B F``, state ``[x, x', delta_e]``.

    ``m x'' + (b + b1) x' + K x + K1 delta_e = F`` and
    ``tau delta_e' = K2 x - delta_e``. With ``tau = 0`` the bob weight is the
    static stiffness ``K1 K2`` and the third state is a decoupled ``-1`` mode
    (ignored by :func:`continuous_poles`). Returns ``(A, B)``.
    """
    m = loop.mass
    lagged = loop.tau > 0
    tau = np.where(lagged, loop.tau, 1.0)
    a = np.zeros((*loop.shape, 3, 3))
    a[..., 0, 1] = 1.0
    a[..., 1, 0] = -np.where(lagged, loop.k, loop.k_total) / m
    a[..., 1, 1] = -(loop.b + loop.b1) / m
    a[..., 1, 2] = np.where(lagged, -loop.k1 / m, 0.0)
    a[..., 2, 0] = np.where(lagged, loop.k2 / tau, 0.0)
    a[..., 2, 2] = np.where(lagged, -1.0 / tau, -1.0)
    bvec = np.zeros((*loop.shape, 3))
    bvec[..., 1] = 1.0 / m
    return a, bvec


def continuous_poles(loop: Loop) -> ComplexArray:
    """s-plane poles of the all-analog loop, shape ``loop.shape + (3,)``.

    Without lag the third entry is ``nan`` (the decoupled placeholder state).
    """
    a, _ = continuous_matrix(loop)
    return _blank_placeholder(loop, np.linalg.eigvals(a).astype(np.complex128))


def _blank_placeholder(loop: Loop, poles: ComplexArray) -> ComplexArray:
    """The placeholder mode of the no-lag case is exactly -1: blank it out."""
    no_lag = loop.tau <= 0
    if np.any(no_lag):
        idx = np.argmin(np.abs(poles + 1.0), axis=-1)
        blank = np.zeros(poles.shape, dtype=bool)
        np.put_along_axis(blank, idx[..., None], no_lag[..., None], axis=-1)
        poles = np.where(blank, np.nan + 0j, poles)
    out: ComplexArray = poles
    return out


@dataclass(frozen=True)
class Mode:
    """A second-order mode: s-plane pole, natural frequency and damping ratio.

    For a complex pair ``s = -zeta omega_n +/- j omega_n sqrt(1 - zeta^2)``.
    When the stick mode is overdamped (two real poles ``p1, p2``) the
    equivalent second-order values ``omega_n = sqrt(p1 p2)``,
    ``zeta = -(p1 + p2) / (2 omega_n) >= 1`` are given, so ``zeta`` is
    continuous through critical damping (which keeps bisection on it sound).
    """

    pole_s: ComplexArray
    omega_n_rad_per_s: FloatArray
    zeta: FloatArray
    omega_d_rad_per_s: FloatArray


def _second_order(s1: ComplexArray, s2: ComplexArray) -> tuple[FloatArray, FloatArray]:
    prod = (s1 * s2).real
    wn = np.sqrt(np.maximum(prod, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = -(s1 + s2).real / (2.0 * wn)
    return wn, zeta


def _classify(
    s: ComplexArray, nyq: FloatArray
) -> tuple[ComplexArray, FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """``(s_ok, |s|, oscillatory, real)`` masks of the stick-mode candidates."""
    finite = np.isfinite(s)
    s_ok = np.where(finite, s, np.inf + 0j)
    below_nyq = np.abs(s_ok.imag) < 0.999 * nyq
    mag = np.abs(s_ok)
    scale = np.where(np.isfinite(mag), mag, 0.0)
    oscill = finite & below_nyq & (s_ok.imag > 1e-9 * np.maximum(scale, 1.0))
    real = finite & below_nyq & (np.abs(s_ok.imag) <= 1e-9 * np.maximum(scale, 1.0))
    return s_ok, mag, oscill, real


def stick_mode_from_s(
    poles_s: ComplexArray, *, nyquist_rad_per_s: Any = np.inf, exclude: Any = None
) -> Mode:
    """Pick the stick mode among s-plane poles (last axis) and describe it.

    Rule (tested against python-control and against the continuous limit):
    discard non-finite poles and poles at or beyond the Nyquist frequency
    (a negative real z-pole maps to ``Im s = pi / T``: that is the fast pole
    the computation delay adds, not the stick). Among the remaining poles in
    the upper half plane, the stick mode is the oscillatory pair with the
    smallest ``|s|``; the sampled stick pair is the one that continues from
    the continuous pair as ``T -> 0`` and it stays the slowest oscillatory
    one. If no oscillatory pole remains, the two slowest real poles form an
    overdamped equivalent (see :class:`Mode`), leaving out the poles marked
    in ``exclude`` (a boolean mask like ``poles_s``: the actuator-lag pole,
    see :func:`_lag_pole_mask`).
    """
    s = np.asarray(poles_s, dtype=np.complex128)
    nyq = np.asarray(nyquist_rad_per_s, dtype=np.float64)[..., None]
    s_ok, mag, oscill, real = _classify(s, nyq)
    if exclude is not None:
        real = real & ~np.asarray(exclude, dtype=bool)

    osc_mag = np.where(oscill, mag, np.inf)
    i_osc = np.argmin(osc_mag, axis=-1)
    has_osc = np.isfinite(np.take_along_axis(osc_mag, i_osc[..., None], -1)[..., 0])
    s_osc = np.take_along_axis(s_ok, i_osc[..., None], -1)[..., 0]

    real_mag = np.where(real, mag, np.inf)
    order = np.argsort(real_mag, axis=-1)
    r1 = np.take_along_axis(s_ok, order[..., :1], -1)[..., 0]
    r2 = np.take_along_axis(s_ok, order[..., 1:2], -1)[..., 0] if s.shape[-1] > 1 else r1
    r1_mag = np.take_along_axis(real_mag, order[..., :1], -1)[..., 0]
    r2_mag = (
        np.take_along_axis(real_mag, order[..., 1:2], -1)[..., 0] if s.shape[-1] > 1 else r1_mag
    )
    has_two_real = np.isfinite(r1_mag) & np.isfinite(r2_mag)

    wn_o = np.abs(s_osc)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta_o = -s_osc.real / wn_o
    r1c = np.where(has_two_real, r1, 0j)
    r2c = np.where(has_two_real, r2, 0j)
    wn_r, zeta_r = _second_order(r1c, r2c)

    nan = np.nan
    pole = np.where(has_osc, s_osc, np.where(has_two_real, r1, nan + 0j))
    wn = np.where(has_osc, wn_o, np.where(has_two_real, wn_r, nan))
    zeta = np.where(has_osc, zeta_o, np.where(has_two_real, zeta_r, nan))
    wd = np.where(has_osc, s_osc.imag, np.where(has_two_real, 0.0, nan))
    return Mode(
        pole_s=pole.astype(np.complex128),
        omega_n_rad_per_s=wn.astype(np.float64),
        zeta=zeta.astype(np.float64),
        omega_d_rad_per_s=wd.astype(np.float64),
    )


def z_to_s(poles_z: ComplexArray, period_s: Any) -> ComplexArray:
    """Map z-plane poles to the s plane, ``s = ln(z) / T`` (z = 0 -> nan)."""
    z = np.asarray(poles_z, dtype=np.complex128)
    t = np.asarray(period_s, dtype=np.float64)[..., None]
    nonzero = np.abs(z) > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(np.where(nonzero, z, 1.0)) / t
    out: ComplexArray = np.where(nonzero, s, np.nan + 0j).astype(np.complex128)
    return out


def _lag_pole_mask(
    vectors: ComplexArray, poles_s: ComplexArray, nyquist_rad_per_s: Any
) -> npt.NDArray[np.bool_]:
    """Mark the actuator-lag pole among the real poles of a loop with lag.

    Near and above critical damping the stick mode has two real poles and the
    elevator actuator lag (brief section 1) adds a third: by position alone
    the three cannot be told apart (with the bob weight coupled in, the lag
    pole moves far from ``-1 / tau``), and taking "the two slowest" paired the
    lag with half of the stick (m = 1, K = 200, zeta = 1, tau = 0.1: poles
    -10 and a double -14.14 gave omega_n = sqrt(10 * 14.14) = 11.89).

    The lag pole is the real pole in which the stick position participates
    least: the modal participation factor ``p_i = v_0i w_i0`` (right
    eigenvectors ``vectors`` as columns, left ones the rows of their inverse;
    state 0 = stick position), scale-free and exactly 0 for an uncoupled lag.
    Near a double stick root the two stick factors grow large (the
    eigenvectors become parallel), which only makes them more clearly the
    stick's. ``poles_s`` are the eigenvalues in the s plane, in the order of
    ``vectors``' columns.
    """
    s = np.asarray(poles_s, dtype=np.complex128)
    nyq = np.asarray(nyquist_rad_per_s, dtype=np.float64)[..., None]
    _, _, _, real = _classify(s, nyq)
    left = np.linalg.pinv(vectors)  # rows: left eigenvectors (no raise if near-defective)
    share = np.abs(vectors[..., 0, :] * left[..., :, 0])
    share = np.where(real, share, np.inf)
    i_lag = np.argmin(share, axis=-1)[..., None]
    found = np.isfinite(np.take_along_axis(share, i_lag, -1)) & (real.sum(-1) >= 3)[..., None]
    mask = np.zeros(s.shape, dtype=bool)
    np.put_along_axis(mask, i_lag, found, axis=-1)
    return mask


def _with_lag_set_aside(loop: Loop, matrix: FloatArray, *, sampled: bool) -> Mode:
    """The stick mode of ``matrix`` (sampled z-plane or continuous s-plane loop);
    where the loop has a lag and no oscillatory pair, without the lag pole."""
    period = loop.period
    if sampled:
        poles_s = z_to_s(np.linalg.eigvals(matrix).astype(np.complex128), period)
        nyq: Any = np.pi / period
    else:
        poles_s = _blank_placeholder(loop, np.linalg.eigvals(matrix).astype(np.complex128))
        nyq = np.inf
    mode = stick_mode_from_s(poles_s, nyquist_rad_per_s=nyq)
    need = (mode.omega_d_rad_per_s == 0.0) & (loop.tau > 0)
    if not np.any(need):
        return mode
    # Rare path, only where needed (eigenvectors cost more): poles and vectors
    # together, so the mask lines up with the poles it marks. A lagged loop has
    # no placeholder pole to blank.
    values, vectors = np.linalg.eig(matrix[need])
    values = values.astype(np.complex128)
    sub_poles = z_to_s(values, period[need]) if sampled else values
    sub_nyq = np.pi / period[need] if sampled else np.inf
    mask = _lag_pole_mask(vectors.astype(np.complex128), sub_poles, sub_nyq)
    sub = stick_mode_from_s(sub_poles, nyquist_rad_per_s=sub_nyq, exclude=mask)
    fields = {}
    for f in dataclasses.fields(Mode):
        merged = np.array(getattr(mode, f.name), copy=True)
        merged[need] = getattr(sub, f.name)
        fields[f.name] = merged
    return Mode(**fields)


def sampled_stick_mode(loop: Loop) -> Mode:
    """The stick mode of the sampled loop from its closed-loop eigenvalues."""
    return _with_lag_set_aside(loop, closed_loop_matrix(loop), sampled=True)


def continuous_stick_mode(loop: Loop) -> Mode:
    """The stick mode of the all-analog loop (same selection rule, no Nyquist limit)."""
    a, _ = continuous_matrix(loop)
    return _with_lag_set_aside(loop, a, sampled=False)
