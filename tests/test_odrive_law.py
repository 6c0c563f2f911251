"""The gradient law in the drive's loop: the gain mapping against ODrive's DBC and its
published cascaded law, the gain-update order's envelope, vel_limit's why."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from odrive_dbc import DBC  # the tests' folder: ODrive's DBCs from odrive-can

from loader_rt.odrive import law
from loader_rt.odrive import protocol as p

gains_st = st.builds(law.Gains, st.floats(0.0, 500.0), st.floats(0.0, 5.0))


@given(old=gains_st, new=gains_st)
@example(old=law.ZERO_GAINS, new=law.Gains(50.0, 0.1))
@example(old=law.Gains(50.0, 0.1), new=law.ZERO_GAINS)
def test_gain_update_order_never_leaves_the_envelope(old: law.Gains, new: law.Gains) -> None:
    """The law between the two gain frames is never stiffer than the stiffer end nor less
    damped than the less damped end (K = pos_gain x vel_gain, b = vel_gain)."""
    mid = law.intermediate(old, new)
    k = [g.pos_gain_per_s * g.vel_gain_nm_s_per_turn for g in (old, mid, new)]
    b = [g.vel_gain_nm_s_per_turn for g in (old, mid, new)]
    assert k[1] <= max(k[0], k[2]) * (1 + 1e-12) + 1e-15
    assert b[1] >= min(b[0], b[2])


def test_the_other_order_would_leave_it() -> None:
    old, new = law.Gains(10.0, 0.1), law.Gains(10.0, 1.0)  # damping up, same pos_gain
    wrong = law.Gains(old.pos_gain_per_s, new.vel_gain_nm_s_per_turn)  # vel first
    assert wrong == new  # pos_gain unchanged: one frame only
    old, new = law.Gains(100.0, 0.1), law.Gains(5.0, 1.0)  # K 10 -> 5, b up
    wrong = law.Gains(old.pos_gain_per_s, new.vel_gain_nm_s_per_turn)
    assert wrong.pos_gain_per_s * wrong.vel_gain_nm_s_per_turn > 10.0  # 100: 10 x stiffer
    assert law.update_order(old, new).pos_first


scales = st.builds(law.DriveScale, st.floats(0.01, 0.3), st.sampled_from([1, -1]),
                   st.floats(-50.0, 50.0))


@given(scale=scales, k=st.floats(10.0, 20_000.0), b=st.floats(1.0, 2_000.0),
       x0=st.floats(-0.1, 0.1), f_ff=st.floats(-200.0, 200.0), x=st.floats(-0.15, 0.15),
       v=st.floats(-1.0, 1.0))
def test_the_drive_renders_the_gradient_law(scale: law.DriveScale, k: float, b: float,
                                            x0: float, f_ff: float, x: float, v: float) -> None:
    """K, b, x0, F_ff through ODrive's DBC (the frames the link sends, decoded by cantools)
    and ODrive's published cascaded law: the force on the stick is the gradient law's
    within the torque quantisation, when vel_limit is set as the link sets it."""
    db = DBC[p.Firmware.V0_6]
    g = law.gains(scale, k, b)
    vel_limit = law.required_vel_limit(scale, k, b, span_m=0.3, v_max_m_per_s=1.0)
    torque_ff = scale.torque(f_ff)
    if abs(torque_ff) > p.TORQUE_FF_MAX_NM:
        return  # refused at start-up (torque range)
    sent = {}
    for msg in (p.SetPosGain(g.pos_gain_per_s), p.SetVelGains(g.vel_gain_nm_s_per_turn, 0.0),
                p.SetInputPos(scale.turns(x0), 0.0, torque_ff),
                p.SetLimits(vel_limit, 60.0)):
        arb_id, data = p.encode(p.Firmware.V0_6, 0, msg)
        sent.update(db.get_message_by_frame_id(arb_id).decode(data))
    # the law inverse, from the decoded frames
    assert sent["Vel_Integrator_Gain"] == 0.0
    assert sent["Vel_Gain"] == pytest.approx(scale.b_rot(b), rel=1e-6)
    assert sent["Pos_Gain"] * sent["Vel_Gain"] == pytest.approx(scale.k_rot(k), rel=1e-6)
    # the stick's state as the drive's encoder sees it (float32 on the wire)
    pos = p.quantise(p.Firmware.V0_6, p.EncoderEstimates(scale.turns(x), scale.turn_rate(v)))
    torque = law.cascaded_torque(
        law.Gains(sent["Pos_Gain"], sent["Vel_Gain"]), input_pos_turns=sent["Input_Pos"],
        vel_ff_turns_per_s=sent["Vel_FF"], torque_ff_nm=sent["Torque_FF"],
        pos_turns=pos.pos_turns, vel_turns_per_s=pos.vel_turns_per_s,
        vel_limit_turns_per_s=sent["Velocity_Limit"])
    f_drive = scale.force(torque)
    f_gradient = k * (x - x0) + b * v + f_ff
    lsb_n = p.TORQUE_FF_LSB_NM * law.TWO_PI / scale.metres_per_turn
    # the torque quantisation (half an LSB of Torque_FF), plus the float32 rounding of
    # positions on the wire (a relative 2^-24 of each turn count), times K
    pos_err_m = (abs(pos.pos_turns) + abs(scale.turns(x0))) * 2 ** -23 * scale.metres_per_turn
    tol = lsb_n / 2 + k * pos_err_m + 1e-5 * (abs(f_gradient) + abs(b * v) + 1)
    assert abs(f_drive - f_gradient) <= tol


def test_odrive_default_vel_limit_renders_most_states_wrong() -> None:
    """vel_limit's why: with ODrive's default 2 turn/s the DMS stick's spring (K 1751 N/m,
    b 171 N s/m, 0.05 m/turn) is clipped: most stick states render > 1 N wrong."""
    scale = law.DriveScale(0.05)
    k, b = 1751.26, 171.04
    g = law.gains(scale, k, b)
    wrong = total = 0
    for i in range(41):
        for j in range(21):
            x, v = -0.15 + 0.0075 * i, -0.5 + 0.05 * j
            pos, vel = scale.turns(x), scale.turn_rate(v)
            def force(limit: float, pos: float = pos, vel: float = vel) -> float:
                return scale.force(law.cascaded_torque(
                    g, input_pos_turns=0.0, vel_ff_turns_per_s=0.0, torque_ff_nm=0.0,
                    pos_turns=pos, vel_turns_per_s=vel, vel_limit_turns_per_s=limit))
            assert force(math.inf) == pytest.approx(k * x + b * v, abs=1e-6)
            total += 1
            wrong += abs(force(2.0) - (k * x + b * v)) > 1.0
            need = law.required_vel_limit(scale, k, b, span_m=0.3, v_max_m_per_s=1.0)
            assert force(need) == pytest.approx(k * x + b * v, abs=1e-6)
    assert wrong / total > 0.5


def test_units_and_the_inverse() -> None:
    s = law.DriveScale(0.05, -1, 3.0)
    assert s.metres(s.turns(0.07)) == pytest.approx(0.07)
    assert s.force(s.torque(123.0)) == pytest.approx(123.0)
    assert s.torque(100.0) == pytest.approx(100.0 * 0.05 / (2 * math.pi))  # d = -1
    k, b = law.law_of(s, law.gains(s, 1751.0, 171.0))
    assert (k, b) == pytest.approx((1751.0, 171.0))
    assert law.gains(s, 0.0, 0.0) == law.ZERO_GAINS
    with pytest.raises(ValueError, match="needs damping"):
        law.gains(s, 100.0, 0.0)
