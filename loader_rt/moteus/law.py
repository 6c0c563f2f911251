"""The paper's gradient law in a moteus's position mode: the scales, their inverse, and
the torque the controller renders.

moteus's position mode (reference, 0x020..0x027; the integral term off, its default)
renders, every PWM cycle,

    ``torque = kp kp_scale (x0 - x) + kd kd_scale (v_cmd - v) + ff``,

clamped to ``+/- maximum_torque``, in output units (rev, rev/s, Nm), with ``kp`` and
``kd`` the configured ``servo.pid_position`` gains. With the mechanical mapping the
ODrive link uses (:class:`~loader_rt.drive_scale.DriveScale`, one rule: ``p = d x / s +
zero`` [rev], ``tau = -d F s / 2 pi``), the gradient law ``F = K (x - x0) + b x' +
F_ff`` is, exactly and for every ``K >= 0`` and ``b >= 0`` (``b = 0`` included: the two
terms are independent, unlike a cascaded loop):

* ``kp_scale = K_rot / kp`` with ``K_rot = K s^2 / 2 pi`` [Nm/rev],
* ``kd_scale = b_rot / kd`` with ``b_rot = b s^2 / 2 pi`` [Nm/(rev/s)],
* ``position = d x0 / s + zero``, ``velocity = 0``, ``ff = -d F_ff s / 2 pi``.

A scale above 1 is beyond the configured gain (the ceiling): a law that needs one is
refused (:func:`scales` raises, the profile check says which). Legacy force commands
are the same mode with both scales 0 and the force in ``ff``: a switch is bumpless.

Pure: the emulated controller (:mod:`loader_rt.plant.moteus_drive`) evaluates
:func:`position_torque` at its control rate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from loader_rt.drive_scale import TWO_PI, DriveScale

SCALE_TOLERANCE = 1e-9
"""A scale this far above 1 is 1 (the rounding of ``K_rot / kp`` at the ceiling)."""


class Gains(NamedTuple):
    """The configured ``servo.pid_position`` gains, the ceilings of every law."""

    kp_nm_per_rev: float
    kd_nm_s_per_rev: float


class Scales(NamedTuple):
    """One command's ``kp_scale`` and ``kd_scale``."""

    kp_scale: float
    kd_scale: float


ZERO_SCALES = Scales(0.0, 0.0)
"""Both scales 0: the controller renders ``ff`` alone (legacy force commands)."""


def scales(scale: DriveScale, gains: Gains, k_n_per_m: float, b_n_s_per_m: float) -> Scales:
    """``(K_rot / kp, b_rot / kd)``; ``ValueError`` for a negative or non-finite law, or
    one beyond the configured gains (a scale above 1)."""
    if not (math.isfinite(k_n_per_m) and math.isfinite(b_n_s_per_m)) \
            or k_n_per_m < 0 or b_n_s_per_m < 0:
        raise ValueError(f"K and b must be finite and >= 0, got {k_n_per_m!r}, {b_n_s_per_m!r}")
    kp_scale = scale.k_rot(k_n_per_m) / gains.kp_nm_per_rev
    kd_scale = scale.b_rot(b_n_s_per_m) / gains.kd_nm_s_per_rev
    if kp_scale > 1 + SCALE_TOLERANCE:
        raise ValueError(f"K = {k_n_per_m:g} N/m is {scale.k_rot(k_n_per_m):.4g} Nm/rev, above "
                         f"the configured kp {gains.kp_nm_per_rev:g} Nm/rev")
    if kd_scale > 1 + SCALE_TOLERANCE:
        raise ValueError(f"b = {b_n_s_per_m:g} N s/m is {scale.b_rot(b_n_s_per_m):.4g} "
                         f"Nm/(rev/s), above the configured kd {gains.kd_nm_s_per_rev:g}")
    return Scales(min(kp_scale, 1.0), min(kd_scale, 1.0))


def law_of(scale: DriveScale, gains: Gains, sc: Scales) -> tuple[float, float]:
    """``(K, b)`` [N/m, N s/m] the controller renders with scales ``sc`` (the inverse)."""
    s2 = scale.metres_per_turn ** 2
    return (sc.kp_scale * gains.kp_nm_per_rev * TWO_PI / s2,
            sc.kd_scale * gains.kd_nm_s_per_rev * TWO_PI / s2)


def position_torque(gains: Gains, *, position_rev: float, velocity_rev_per_s: float,
                    feedforward_nm: float, kp_scale: float, kd_scale: float,
                    maximum_torque_nm: float, pos_rev: float, vel_rev_per_s: float) -> float:
    """moteus position mode's torque (module docstring), clamped to ``maximum_torque``."""
    torque = (gains.kp_nm_per_rev * kp_scale * (position_rev - pos_rev)
              + gains.kd_nm_s_per_rev * kd_scale * (velocity_rev_per_s - vel_rev_per_s)
              + feedforward_nm)
    lim = abs(maximum_torque_nm)
    return lim if torque > lim else -lim if torque < -lim else torque


def zero_velocity_torque(kd_nm_s_per_rev: float, vel_rev_per_s: float,
                         maximum_torque_nm: float) -> float:
    """Zero-velocity mode (12, the default ``servo.timeout_mode``): ``-kd v``, clamped to
    ``servo.timeout_max_torque_Nm`` in the timeout state."""
    return position_torque(Gains(0.0, kd_nm_s_per_rev), position_rev=0.0,
                           velocity_rev_per_s=0.0, feedforward_nm=0.0, kp_scale=0.0,
                           kd_scale=1.0, maximum_torque_nm=maximum_torque_nm, pos_rev=0.0,
                           vel_rev_per_s=vel_rev_per_s)


__all__ = ["SCALE_TOLERANCE", "ZERO_SCALES", "Gains", "Scales", "law_of", "position_torque",
           "scales", "zero_velocity_torque"]
