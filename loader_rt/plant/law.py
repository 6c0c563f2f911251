"""The loader's force laws (brief section 6) and the fades between them.

A :class:`Law` is passive, a held force command or the gradient law
``K dz(x - x0) + b x' + F_ff``; a :class:`Drive` is what the loader renders, a target
law optionally faded in from a start law by :func:`smoothstep` (:func:`blend`, the
one definition of the fade). Pure.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PASSIVE", "Coefficients", "Drive", "Law", "blend", "smoothstep"]


Coefficients = tuple[float, float, float]
"""``(k, c, f)``: a law ``k x + c x' + f`` in one dead-band regime."""


@dataclass(frozen=True, slots=True)
class Law:
    """Loader force law ``K dz(x - x0) + b x' + F`` (``dz`` = dead band when enabled).

    Passive is all zeros, a legacy force command is ``force_n`` alone, the gradient
    command is ``(K, b, x0, F_ff)`` with ``dead_band=True``.
    """

    gradient_n_per_m: float = 0.0
    damping_n_s_per_m: float = 0.0
    centre_m: float = 0.0
    force_n: float = 0.0
    dead_band: bool = False

    @classmethod
    def force(cls, force_n: float) -> Law:
        """A held force command (legacy mode, DAC with zero-order hold)."""
        return cls(force_n=force_n)

    @classmethod
    def gradient(
        cls, gradient_n_per_m: float, damping_n_s_per_m: float, centre_m: float = 0.0,
        offset_force_n: float = 0.0,
    ) -> Law:
        """The gradient command of brief section 6 (dead band applies)."""
        return cls(gradient_n_per_m, damping_n_s_per_m, centre_m, offset_force_n, True)

    @classmethod
    def spring(cls, gradient_n_per_m: float, damping_n_s_per_m: float) -> Law:
        """A plain centring spring about 0 (the watchdog's safe state)."""
        return cls(gradient_n_per_m, damping_n_s_per_m)

    def coefficients(self, x_m: float, dead_band_m: float) -> Coefficients:
        """``(k, c, f)`` with the law equal to ``k x + c x' + f`` in the regime of ``x_m``."""
        k = self.gradient_n_per_m
        f = self.force_n - k * self.centre_m
        if self.dead_band and dead_band_m > 0.0 and k != 0.0:
            e = x_m - self.centre_m
            if e > dead_band_m:
                f -= k * dead_band_m
            elif e < -dead_band_m:
                f += k * dead_band_m
            else:
                return 0.0, self.damping_n_s_per_m, self.force_n
        return k, self.damping_n_s_per_m, f

    def value_n(self, x_m: float, v_m_per_s: float, dead_band_m: float) -> float:
        """The law's force at position ``x_m`` and velocity ``v_m_per_s`` (no limits)."""
        k, c, f = self.coefficients(x_m, dead_band_m)
        return k * x_m + c * v_m_per_s + f


PASSIVE = Law()


def smoothstep(u: float) -> float:
    """The fade's weight at the fraction ``u`` of it (0 before, 1 after; no slope at
    either end, so a fade has no force or force-rate step)."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


def blend(a: float, start: Coefficients, target: Coefficients) -> Coefficients:
    """``(1 - a) start + a target``, the fade's law at weight ``a`` (as ``start + a
    (target - start)``: the target's own floats at ``a = 1``)."""
    if a >= 1.0:
        return target
    k1, c1, f1 = start
    k2, c2, f2 = target
    return k1 + a * (k2 - k1), c1 + a * (c2 - c1), f1 + a * (f2 - f1)


@dataclass(frozen=True, slots=True)
class Drive:
    """What the loader renders: ``(1 - a) start + a target`` with ``a`` rising from 0 to 1
    over ``[fade_start_s, fade_start_s + fade_s]`` (smoothstep: no force or force-rate step)."""

    target: Law = PASSIVE
    start: Law = PASSIVE
    fade_start_s: float = 0.0
    fade_s: float = 0.0

    def alpha(self, t_s: float) -> float:
        """Blend weight of the target at ``t_s``."""
        if self.fade_s <= 0.0:
            return 1.0
        return smoothstep((t_s - self.fade_start_s) / self.fade_s)

    def fading(self, t0_s: float, t1_s: float) -> bool:
        """True if the blend changes anywhere in ``(t0_s, t1_s)``."""
        return (
            self.fade_s > 0.0
            and t0_s < self.fade_start_s + self.fade_s
            and t1_s > self.fade_start_s
        )

    def settled(self, t_s: float) -> bool:
        """True if the drive is its target law from ``t_s`` on: :meth:`fading` is false for
        every interval that starts at ``t_s`` and :meth:`alpha` is exactly 1 at every later
        instant (both monotone in ``t_s``)."""
        fade_s = self.fade_s
        return fade_s <= 0.0 or (t_s >= self.fade_start_s + fade_s
                                 and (t_s - self.fade_start_s) / fade_s >= 1.0)

    def coefficients(self, x_m: float, t_s: float, dead_band_m: float) -> Coefficients:
        """Blended ``(k, c, f)`` at position ``x_m`` and time ``t_s``."""
        a = self.alpha(t_s)
        target = self.target.coefficients(x_m, dead_band_m)
        if a >= 1.0:
            return target
        return blend(a, self.start.coefficients(x_m, dead_band_m), target)
