"""The paper's gradient law in an ODrive's own loop: units, gains, their update order,
the velocity limit, and the drive's published cascaded law.

With ``s`` metres of grip travel per motor turn and ``d`` the direction (+1/-1), a
stick at ``x`` [m] is at ``p = d x / s + zero`` [turn]; the force ``F`` the loader
applies to the stick (the project's sign: ``F = K (x - x0) + b x' + F_ff`` opposes
the spring's displacement) is the motor torque ``tau = -d F s / 2 pi`` [Nm]. So the
gradient law ``K (x - x0) + b x' + F_ff`` is, in the drive's units,

* ``K_rot = K s^2 / 2 pi`` [Nm/turn], ``b_rot = b s^2 / 2 pi`` [Nm/(turn/s)]
  (the direction squares away),
* ``input_pos = d x0 / s + zero``, ``torque_ff = -d F_ff s / 2 pi``,

and the drive's position loop with the integrator off (ODrive's ``Controller::update``:
``vel_des = pos_gain (input_pos - pos) + vel_ff``, clamped to ``+/- vel_limit``;
``torque = vel_gain (vel_des - vel) + torque_ff``) renders
``torque = torque_ff - vel_gain pos_gain (pos - input_pos) - vel_gain vel`` when
``vel_gain = b_rot`` and ``pos_gain = K_rot / b_rot``: exactly the gradient law, at
the drive's control rate. Hence two rules: ``K > 0`` needs ``b > 0`` (a stated
:data:`B_MIN_N_S_PER_M` floor, below it a profile is refused), and ``vel_limit`` must
not clip ``vel_des`` anywhere the stick can be (:func:`required_vel_limit`).

Pure: no I/O; the emulated drive (:mod:`loader_rt.plant.odrive_drive`) evaluates
:func:`cascaded_step` every control period.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from loader_rt.drive_scale import TWO_PI, DriveScale

B_MIN_N_S_PER_M = 1.0
"""The smallest damping a gradient law with ``K > 0`` may have by default: the drive
renders ``K`` as ``pos_gain * vel_gain`` with ``vel_gain = b_rot``, so ``b = 0`` is no
spring at all and a tiny ``b`` a huge ``pos_gain`` whose ``vel_des`` the velocity limit
clips. A profile may raise it (``b_min_n_s_per_m``)."""

VEL_LIMIT_MARGIN = 1.25
"""``vel_limit`` is set this much above the largest ``vel_des`` the law can ask for
(ODrive also disarms above ``vel_limit_tolerance`` x vel_limit, 1.2 by default: the
margin keeps a stick moving at ``v_max`` clear of it)."""


class Gains(NamedTuple):
    """The drive's position-loop gains (integrator always 0)."""

    pos_gain_per_s: float
    vel_gain_nm_s_per_turn: float


ZERO_GAINS = Gains(0.0, 0.0)
"""Both gains 0: the drive renders ``torque_ff`` alone (legacy force commands)."""


def gains(scale: DriveScale, k_n_per_m: float, b_n_s_per_m: float) -> Gains:
    """``vel_gain = b_rot``, ``pos_gain = K_rot / b_rot``; ``ValueError`` for ``K > 0``
    with ``b <= 0`` (no spring without damping in a cascaded loop) or a negative gain."""
    if k_n_per_m < 0 or b_n_s_per_m < 0 or not (math.isfinite(k_n_per_m)
                                                and math.isfinite(b_n_s_per_m)):
        raise ValueError(f"K and b must be finite and >= 0, got {k_n_per_m!r}, {b_n_s_per_m!r}")
    vel_gain = scale.b_rot(b_n_s_per_m)
    if vel_gain <= 0.0:
        if k_n_per_m > 0.0:
            raise ValueError(f"a gradient K = {k_n_per_m:g} N/m needs damping b > 0 "
                             "(the drive renders K as pos_gain x vel_gain)")
        return ZERO_GAINS
    return Gains(scale.k_rot(k_n_per_m) / vel_gain, vel_gain)


def law_of(scale: DriveScale, g: Gains) -> tuple[float, float]:
    """``(K, b)`` [N/m, N s/m] the drive renders with gains ``g`` (the inverse)."""
    s2 = scale.metres_per_turn ** 2
    return g.pos_gain_per_s * g.vel_gain_nm_s_per_turn * TWO_PI / s2, \
        g.vel_gain_nm_s_per_turn * TWO_PI / s2


class GainStep(NamedTuple):
    """One frame of a gain update (sent in this order)."""

    pos_first: bool
    """Set_Pos_Gain before Set_Vel_Gains."""
    send_pos: bool
    send_vel: bool


def update_order(old: Gains, new: Gains) -> GainStep:
    """The order of the two gain frames that keeps the law between them safe.

    The drive takes Set_Pos_Gain and Set_Vel_Gains one at a time, so for a drive cycle
    or two it renders one old and one new gain. Vel first renders
    ``(pos_old, vel_new)``: ``b = b_new``, ``K = K_old b_new / b_old``; pos first renders
    ``(pos_new, vel_old)``: ``b = b_old``, ``K = K_new b_old / b_new``. Both keep the
    damping at or above ``min(b_old, b_new)``; the stiffness stays at or below
    ``max(K_old, K_new)`` with vel first when the damping falls (``b_new <= b_old``) and
    with pos first when it rises. A gain that does not change is not sent.
    """
    send_pos = new.pos_gain_per_s != old.pos_gain_per_s
    send_vel = new.vel_gain_nm_s_per_turn != old.vel_gain_nm_s_per_turn
    return GainStep(new.vel_gain_nm_s_per_turn > old.vel_gain_nm_s_per_turn, send_pos, send_vel)


def intermediate(old: Gains, new: Gains) -> Gains:
    """The gains the drive holds between the two frames of :func:`update_order`."""
    step = update_order(old, new)
    if not (step.send_pos and step.send_vel):
        return new if (step.send_pos or step.send_vel) else old
    if step.pos_first:
        return Gains(new.pos_gain_per_s, old.vel_gain_nm_s_per_turn)
    return Gains(old.pos_gain_per_s, new.vel_gain_nm_s_per_turn)


def required_vel_limit(scale: DriveScale, k_n_per_m: float, b_n_s_per_m: float, *,
                       span_m: float, v_max_m_per_s: float,
                       margin: float = VEL_LIMIT_MARGIN) -> float:
    """The smallest ``vel_limit`` [turn/s] that never clips the law's ``vel_des``.

    ``vel_des = pos_gain (input_pos - pos) = (K / b) (x0 - x) / s`` is clamped to
    ``+/- vel_limit``: wherever ``|K/b (x - x0)|`` exceeds it the drive renders a softer
    spring. So ``vel_limit >= margin ((K/b) span + v_max) / s``: ``span`` the largest
    ``|x - x0|`` (stop to stop), ``v_max`` the fastest stick (ODrive disarms above
    ``vel_limit_tolerance`` x vel_limit). With ODrive's default 2 turn/s a DMS stick's
    spring is clipped beyond a few millimetres (tests/test_odrive_law.py).
    """
    ratio = k_n_per_m / b_n_s_per_m if b_n_s_per_m > 0 else 0.0
    return margin * (ratio * span_m + v_max_m_per_s) / scale.metres_per_turn


class CascadedStep(NamedTuple):
    """One evaluation of the drive's cascaded loop (:func:`cascaded_step`)."""

    torque_nm: float
    """The torque commanded (after the torque clamp)."""
    vel_error_turns_per_s: float
    """``vel_des - vel``, ``vel_des`` after the velocity clamp (the integrator's input)."""
    limited: bool
    """The torque clamp bound (ODrive then decays the integrator instead of growing it)."""


def cascaded_step(g: Gains, *, input_pos_turns: float, vel_ff_turns_per_s: float,
                  torque_ff_nm: float, pos_turns: float, vel_turns_per_s: float,
                  vel_limit_turns_per_s: float = math.inf,
                  torque_limit_nm: float = math.inf, integrator_nm: float = 0.0) -> CascadedStep:
    """The torque ODrive's cascaded position loop commands (its ``Controller::update``
    in POSITION_CONTROL with PASSTHROUGH input), with what its velocity integrator reads.

    ``vel_des = pos_gain (input_pos - pos) + vel_ff``, clamped to ``+/- vel_limit``;
    ``torque = vel_gain (vel_des - vel) + integrator + torque_ff``, clamped to
    ``+/- torque_limit`` (the current limit times the torque constant). With the
    integrator off and no clamp active:
    ``torque_ff - vel_gain pos_gain (pos - input_pos) - vel_gain vel``. With
    ``pos_gain = 0`` and ``vel_ff = input_vel`` it is VELOCITY_CONTROL's loop.
    """
    vel_des = g.pos_gain_per_s * (input_pos_turns - pos_turns) + vel_ff_turns_per_s
    if vel_des > vel_limit_turns_per_s:
        vel_des = vel_limit_turns_per_s
    elif vel_des < -vel_limit_turns_per_s:
        vel_des = -vel_limit_turns_per_s
    v_err = vel_des - vel_turns_per_s
    torque = g.vel_gain_nm_s_per_turn * v_err + integrator_nm + torque_ff_nm
    if torque > torque_limit_nm:
        return CascadedStep(torque_limit_nm, v_err, True)
    if torque < -torque_limit_nm:
        return CascadedStep(-torque_limit_nm, v_err, True)
    return CascadedStep(torque, v_err, False)


def cascaded_torque(g: Gains, *, input_pos_turns: float, vel_ff_turns_per_s: float,
                    torque_ff_nm: float, pos_turns: float, vel_turns_per_s: float,
                    vel_limit_turns_per_s: float = math.inf,
                    torque_limit_nm: float = math.inf, integrator_nm: float = 0.0) -> float:
    """The torque of :func:`cascaded_step` (the drive's published law)."""
    return cascaded_step(g, input_pos_turns=input_pos_turns,
                         vel_ff_turns_per_s=vel_ff_turns_per_s, torque_ff_nm=torque_ff_nm,
                         pos_turns=pos_turns, vel_turns_per_s=vel_turns_per_s,
                         vel_limit_turns_per_s=vel_limit_turns_per_s,
                         torque_limit_nm=torque_limit_nm, integrator_nm=integrator_nm).torque_nm

__all__ = ["B_MIN_N_S_PER_M", "TWO_PI", "VEL_LIMIT_MARGIN", "ZERO_GAINS", "CascadedStep",
           "DriveScale", "GainStep", "Gains", "cascaded_step", "cascaded_torque", "gains",
           "intermediate", "law_of", "required_vel_limit", "update_order"]
