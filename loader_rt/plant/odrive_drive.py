"""One emulated ODrive axis: the stick the project already models, behind the drive's
documented behaviour (ODrive's ``Controller::update`` and ``Axis`` state machine).

The stick is the plant's own (:func:`loader_rt.plant.dynamics.advance` with the
profile's :class:`~loader_rt.plant.hardware.PlantParams` and pilot: mass, end stops,
friction); what acts on it is the drive:

* **the control loop** at the drive's control rate (``loader.inner_rate_hz``, 8 kHz
  on an ODrive): every control period the torque is computed from the state at its
  start by ODrive's cascaded P-PI law (:func:`loader_rt.odrive.law.cascaded_step`:
  ``vel_limit`` clamp, velocity integrator, torque clamp at ``current_limit x
  torque_constant``) and held for the period (a zero-order hold: ``advance`` under a
  constant force). POSITION_CONTROL (``input_pos``, ``vel_ff``, ``torque_ff``),
  VELOCITY_CONTROL (``pos_gain`` out of the loop; Set_Input_Vel is not in the
  message set, so its setpoint stays 0) and TORQUE_CONTROL (``input_torque``,
  held inside the velocity limit as ``enable_torque_mode_vel_limit`` does) are
  emulated, each with PASSTHROUGH input (other input modes pass the setpoint through
  unfiltered: counted, not emulated). The integrator grows by
  ``vel_integrator_gain x period x vel_error`` and decays by 0.99 a period while the
  torque clamp binds (ODrive's anti-windup);
* **the wire's resolution**: the drive reads what the frame carries (``Torque_FF`` and
  ``Vel_FF`` in int16 mNm / mturn/s: :func:`loader_rt.odrive.protocol.decode`);
* **the state machine**: IDLE (no torque) and CLOSED_LOOP_CONTROL; entering closed loop
  sets ``input_pos`` to the position estimate and clears the integrator (ODrive's
  transient-free start); any error disarms to IDLE with its bit set (the watchdog's
  ``WATCHDOG_TIMER_EXPIRED``, an overspeed beyond ``vel_limit_tolerance x vel_limit``,
  an ESTOP, or one injected); CLOSED_LOOP_CONTROL is refused while an error is active;
  Clear_Errors clears them (it does not re-arm: the host asks again);
* **the watchdog**: fed by setpoints (Set_Input_Pos / _Vel / _Torque) and on entering
  closed loop; checked every control period while armed; expired -> IDLE with the bit.

Pure: decoded messages in, messages out, no bus, no clock (the node,
:mod:`loader_rt.plant.odrive_node`, gives the times).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import OdriveAxis
from loader_rt.odrive.law import Gains, cascaded_step
from loader_rt.plant.dynamics import PilotForce, PlantParams, PlantState, advance
from loader_rt.plant.law import Drive, Law

__all__ = ["DEFAULT_GAINS", "DEFAULT_VEL_LIMIT_TURNS_PER_S", "VEL_LIMIT_TOLERANCE",
           "VERSION", "DriveWatchdog", "EmulatedAxis"]

DEFAULT_VEL_LIMIT_TURNS_PER_S = 2.0
"""ODrive's default ``controller.config.vel_limit``: a host that never sends Set_Limits
gets it (and a clipped spring, README)."""
DEFAULT_GAINS = (20.0, 1 / 6, 1 / 3)
"""ODrive's default ``pos_gain``, ``vel_gain``, ``vel_integrator_gain``."""
VEL_LIMIT_TOLERANCE = 1.2
"""ODrive's default ``vel_limit_tolerance``: beyond it x ``vel_limit`` the drive disarms
(``enable_overspeed_error``)."""
INTEGRATOR_DECAY = 0.99
"""ODrive's anti-windup: the integrator's factor per period while the torque clamp binds."""
VERSION = p.Version(protocol_version=2, hw_major=3, hw_minor=6, hw_variant=56, fw_major=0,
                    fw_minor=6, fw_revision=10, fw_unreleased=0)
"""What the emulated 0.6 drive answers to Get_Version (an ODrive 3.6-56V, fw 0.6.10)."""

_OVERSPEED = {p.Firmware.V0_6: 0x8000, p.Firmware.V0_5: 0x200}
"""0.6 VELOCITY_LIMIT_VIOLATION; 0.5 CONTROLLER_FAILED (the controller's OVERSPEED)."""
_ESTOP = {p.Firmware.V0_6: 0x2000000, p.Firmware.V0_5: 0x4000}
_DISARMED = 3
"""0.6 ProcedureResult DISARMED (the heartbeat's after an error disarmed the axis)."""


@dataclasses.dataclass(frozen=True, slots=True)
class DriveWatchdog:
    """The drive's own watchdog configuration (set over USB on a real drive)."""

    enabled: bool
    timeout_s: float


class EmulatedAxis:
    """One ODrive axis with its stick (see the module docstring).

    Parameters
    ----------
    od
        The axis's drive as the profile declares it (node, firmware, scale, rates,
        torque constant, current limit, SDO endpoint ids).
    params
        The stick's hardware (:meth:`PlantParams.from_config`); the node gives the
        drive's control period as ``inner_step_s``, the loader's own damping removed
        where the drive renders it (``drive_damping``) and no law force limit (the
        drive clamps its torque itself).
    pilot
        The pilot's force on the stick.
    watchdog
        The drive's watchdog (default: as the profile declares it).
    """

    def __init__(self, od: OdriveAxis, params: PlantParams, pilot: PilotForce, *,
                 watchdog: DriveWatchdog | None = None) -> None:
        self.od, self.params, self.pilot = od, params, pilot
        self.fw = od.firmware
        self.scale = od.scale
        self.period_s = params.inner_step_s
        self.watchdog = watchdog or DriveWatchdog(od.enable_watchdog, od.watchdog_timeout_s)
        self.stick = PlantState()
        self.axis_state = p.AxisState.IDLE
        self.control_mode = p.ControlMode.POSITION_CONTROL
        self.input_mode = p.InputMode.PASSTHROUGH
        pos_gain, vel_gain, vig = DEFAULT_GAINS
        self.gains = Gains(pos_gain, vel_gain)
        self.vel_integrator_gain = vig
        self.vel_limit = DEFAULT_VEL_LIMIT_TURNS_PER_S
        self.torque_limit_nm = od.current_limit_a * od.torque_constant_nm_per_a
        self.input_pos = od.scale.zero_turns
        self.vel_ff = self.torque_ff = self.input_torque = self.input_vel = 0.0
        self.integrator_nm = 0.0
        self.errors = 0
        self.disarm_reason = 0
        self.fed_s = 0.0
        self.disarmed_s: float | None = None
        """When an error last disarmed the axis (the drive's clock)."""
        self.unsupported = 0
        """Frames asking for what is not emulated (input modes other than PASSTHROUGH,
        VOLTAGE_CONTROL): the setpoint passes through / no torque."""

    # ------------------------------------------------------------------ what it reads
    @property
    def armed(self) -> bool:
        return self.axis_state == p.AxisState.CLOSED_LOOP_CONTROL

    def pos_turns(self) -> float:
        return self.scale.turns(self.stick.position_m)

    def vel_turns_per_s(self) -> float:
        s = self.stick
        return 0.0 if s.stuck else self.scale.turn_rate(s.velocity_m_per_s)

    # ------------------------------------------------------------------ host messages
    def handle(self, msg: Any, t_s: float) -> Any | None:
        """A decoded host frame at ``t_s``; the reply to send, if any (TxSdo)."""
        if isinstance(msg, p.SetInputPos):
            self.input_pos, self.vel_ff, self.torque_ff = msg
            self.fed_s = t_s
        elif isinstance(msg, p.SetInputTorque):
            self.input_torque = msg.input_torque_nm
            self.fed_s = t_s
        elif isinstance(msg, p.SetAxisState):
            self._request(msg.requested_state, t_s)
        elif isinstance(msg, p.SetControllerMode):
            self._mode(msg)
        elif isinstance(msg, p.SetLimits):
            self.vel_limit = abs(msg.velocity_limit_turns_per_s)
            self.torque_limit_nm = abs(msg.current_limit_a) * self.od.torque_constant_nm_per_a
        elif isinstance(msg, p.SetPosGain):
            self.gains = Gains(msg.pos_gain_per_s, self.gains.vel_gain_nm_s_per_turn)
        elif isinstance(msg, p.SetVelGains):
            self.gains = Gains(self.gains.pos_gain_per_s, msg.vel_gain_nm_s_per_turn)
            self.vel_integrator_gain = msg.vel_integrator_gain
        elif isinstance(msg, p.ClearErrors):
            self.errors = self.disarm_reason = 0
        elif isinstance(msg, p.RxSdo):
            return self._sdo(msg)
        return None

    def estop(self) -> None:
        self.fail(_ESTOP[self.fw])

    def _request(self, state: int, t_s: float) -> None:
        if state == p.AxisState.CLOSED_LOOP_CONTROL:
            if self.errors or self.armed:
                return  # refused with an active error (ODrive stays IDLE); no-op if armed
            self.axis_state = p.AxisState.CLOSED_LOOP_CONTROL
            self.input_pos = self.pos_turns()  # no transient on entering closed loop
            self.integrator_nm = 0.0
            self.fed_s = t_s
        elif state == p.AxisState.IDLE:
            self.axis_state = p.AxisState.IDLE
        else:
            self.unsupported += 1  # calibration and the rest: not emulated

    def _mode(self, msg: p.SetControllerMode) -> None:
        try:
            self.control_mode = p.ControlMode(msg.control_mode)
            self.input_mode = p.InputMode(msg.input_mode)
        except ValueError:
            self.unsupported += 1
            return
        if self.input_mode is not p.InputMode.PASSTHROUGH \
                or self.control_mode is p.ControlMode.VOLTAGE_CONTROL:
            self.unsupported += 1

    def _sdo(self, msg: p.RxSdo) -> p.TxSdo | None:
        ids = self.od.watchdog_sdo_ids
        if self.fw is not p.Firmware.V0_6 or ids is None or msg.endpoint_id not in ids:
            return None  # an endpoint this emulator does not hold: no answer
        enable = msg.endpoint_id == ids[0]
        if msg.opcode == p.SdoOpcode.WRITE:
            self.watchdog = dataclasses.replace(
                self.watchdog, **({"enabled": bool(msg.value & 0xFF)} if enable
                                  else {"timeout_s": p.sdo_float(msg.value)}))
        value = p.sdo_raw(self.watchdog.enabled) if enable else p.sdo_raw(self.watchdog.timeout_s)
        return p.TxSdo(msg.endpoint_id, value)

    # ------------------------------------------------------------------ errors
    def fail(self, bits: int, t_s: float | None = None) -> None:
        """Errors ``bits`` (the firmware's axis error bits) at ``t_s``: disarm to IDLE,
        latched until Clear_Errors."""
        if self.armed:
            self.disarm_reason |= bits
            self.disarmed_s = t_s
        self.errors |= bits
        self.axis_state = p.AxisState.IDLE
        self.integrator_nm = 0.0

    def check(self, t_s: float) -> None:
        """The drive's per-period checks while armed: watchdog, overspeed."""
        if not self.armed:
            return
        wd = self.watchdog
        if wd.enabled and t_s - self.fed_s > wd.timeout_s + 1e-9:
            self.fail(p.WATCHDOG_EXPIRED[self.fw], t_s)
        elif abs(self.vel_turns_per_s()) > VEL_LIMIT_TOLERANCE * self.vel_limit:
            self.fail(_OVERSPEED[self.fw], t_s)

    # ------------------------------------------------------------------ the control loop
    def torque_nm(self) -> tuple[float, float, bool]:
        """``(torque, velocity error, clamped)`` the controller commands from the state
        now (no side effect; 0 disarmed)."""
        if not self.armed:
            return 0.0, 0.0, False
        pos, vel = self.pos_turns(), self.vel_turns_per_s()
        mode = self.control_mode
        if mode is p.ControlMode.TORQUE_CONTROL:
            g = self.gains.vel_gain_nm_s_per_turn
            t = self.input_torque
            hi, lo = (self.vel_limit - vel) * g, (-self.vel_limit - vel) * g
            t = hi if t > hi else lo if t < lo else t
            lim = self.torque_limit_nm
            return (lim if t > lim else -lim if t < -lim else t), 0.0, abs(t) > lim
        if mode is p.ControlMode.VOLTAGE_CONTROL:
            return 0.0, 0.0, False
        velocity = mode is p.ControlMode.VELOCITY_CONTROL
        got = cascaded_step(
            Gains(0.0, self.gains.vel_gain_nm_s_per_turn) if velocity else self.gains,
            input_pos_turns=self.input_pos, torque_ff_nm=self.torque_ff,
            vel_ff_turns_per_s=self.input_vel if velocity else self.vel_ff,
            pos_turns=pos, vel_turns_per_s=vel, vel_limit_turns_per_s=self.vel_limit,
            torque_limit_nm=self.torque_limit_nm, integrator_nm=self.integrator_nm)
        return got.torque_nm, got.vel_error_turns_per_s, got.limited

    def force_n(self) -> float:
        """The loader force on the stick of :meth:`torque_nm` (the plant's sign)."""
        return self.scale.force(self.torque_nm()[0])

    def control_period(self, t0_s: float, t1_s: float) -> None:
        """One control period ``[t0, t1)``: checks, the torque from the state at ``t0``,
        the integrator, then the stick under that torque held (ZOH)."""
        self.check(t0_s)
        torque, v_err, limited = self.torque_nm()
        if self.armed and self.control_mode is not p.ControlMode.TORQUE_CONTROL:
            if limited:
                self.integrator_nm *= INTEGRATOR_DECAY
            else:
                self.integrator_nm += self.vel_integrator_gain * (t1_s - t0_s) * v_err
        force = self.scale.force(torque)
        self.stick = advance(self.stick, self.params, Drive(Law.force(force)), self.pilot,
                             t0_s, t1_s)

    # ------------------------------------------------------------------ what it says
    def heartbeat(self) -> p.Heartbeat:
        if self.fw is p.Firmware.V0_6:
            return p.Heartbeat(self.errors, int(self.axis_state),
                               _DISARMED if self.disarm_reason else 0, 0)
        controller = int(bool(self.errors & _OVERSPEED[self.fw]))
        return p.Heartbeat(self.errors, int(self.axis_state), 0, 0, 0, 0, controller)

    def estimates(self) -> p.EncoderEstimates:
        return p.EncoderEstimates(self.pos_turns(), self.vel_turns_per_s())

    def torques(self) -> p.Torques:
        torque = self.torque_nm()[0]
        return p.Torques(torque, torque)

    def error_status(self) -> p.GetError:
        return p.GetError(self.errors, self.disarm_reason)
