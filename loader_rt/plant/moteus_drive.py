"""One emulated moteus controller: the stick the project already models, behind the
controller's documented behaviour (mjbots ``docs/reference.md``: the register command
set, position mode, the position timeout).

The stick is the plant's own (:func:`loader_rt.plant.dynamics.advance` with the
profile's :class:`~loader_rt.plant.hardware.PlantParams` and pilot: mass, damping, end
stops, friction); what acts on it is the controller:

* **position mode (10)** at the control rate (``loader.inner_rate_hz``, moteus's PWM
  rate, 30 kHz by default): every control period the torque is computed from the state
  at its start, ``kp kp_scale (x0 - x) + kd kd_scale (v_cmd - v) + ff`` clamped to the
  command's ``maximum_torque`` (:func:`loader_rt.moteus.law.position_torque`), and held
  for the period (a zero-order hold). A mode-10 command sets every position register:
  those it does not carry take their documented defaults (position, velocity and
  feedforward 0, both scales 1, the configured maximum torque, the default timeout);
  a NaN position holds the present one, another NaN or infinite register is unset;
* **the per-command watchdog**: a mode-10 command feeds it; ``watchdog_timeout`` after
  the last one (0: the configured default, NaN: none) the controller enters the
  position timeout, mode 11, latched: there ``servo.timeout_mode`` renders (12: zero
  velocity, ``-kd v`` clamped to ``servo.timeout_max_torque_Nm``; 0: no torque), and
  only a stop (mode 0) leaves it; mode-10 commands are ignored meanwhile;
* **faults**: an injected fault (a code of register 0x00f) is mode 1, no torque, until
  a stop;
* **the query**: the registers asked, at the width asked, in the reply (mode, position,
  velocity, torque, voltage, temperature, fault; registers it does not hold are left
  out).

Not emulated: the integral term (0 by default), trajectory limits (velocity/accel
limits, NaN by default), ``kd_scale <= kp_scale`` (documented, but reported absent from
the firmware's PID: README), the current loop's own dynamics.

Pure: parsed frames in, reply values out, no bus, no clock (the node,
:mod:`loader_rt.plant.moteus_node`, gives the times).
"""

from __future__ import annotations

import math

from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import MoteusAxis
from loader_rt.moteus.law import position_torque, zero_velocity_torque
from loader_rt.plant.dynamics import PilotForce, PlantParams, PlantState, advance
from loader_rt.plant.law import Drive, Law

__all__ = ["DEFAULT_TIMEOUT_S", "SUPPLY_V", "TEMPERATURE_C", "EmulatedController"]

DEFAULT_TIMEOUT_S = 0.1
"""``servo.default_timeout_s`` as shipped (a command with ``watchdog_timeout`` 0 uses it)."""
SUPPLY_V = 24.0
TEMPERATURE_C = 30.0
_DEFAULTS = {p.Reg.COMMAND_POSITION: 0.0, p.Reg.COMMAND_VELOCITY: 0.0,
             p.Reg.COMMAND_FEEDFORWARD_TORQUE: 0.0, p.Reg.COMMAND_KP_SCALE: 1.0,
             p.Reg.COMMAND_KD_SCALE: 1.0, p.Reg.COMMAND_TIMEOUT: 0.0}


class EmulatedController:
    """One moteus with its stick (see the module docstring).

    Parameters
    ----------
    mo
        The axis's controller as the profile declares it (id, scale, gains, torque,
        timeout mode).
    params
        The stick's hardware (:meth:`PlantParams.from_config`), with the control period
        as ``inner_step_s`` and no law force limit (the controller clamps its torque).
    pilot
        The pilot's force on the stick.
    """

    def __init__(self, mo: MoteusAxis, params: PlantParams, pilot: PilotForce) -> None:
        self.mo, self.params, self.pilot = mo, params, pilot
        self.scale = mo.scale
        self.period_s = params.inner_step_s
        self.stick = PlantState()
        self.mode = p.Mode.STOPPED
        self.registers: dict[int, float] = {}
        self.fed_s = 0.0
        self.timeout_s = math.inf
        self.fault = 0
        self.latched_s: float | None = None
        """When the watchdog last latched (the controller's clock)."""
        self.commands = 0
        self.unsupported = 0
        """Frames asking for a mode that is not emulated (they change nothing)."""

    # ------------------------------------------------------------------ what it reads
    def pos_rev(self) -> float:
        return self.scale.turns(self.stick.position_m)

    def vel_rev_per_s(self) -> float:
        s = self.stick
        return 0.0 if s.stuck else self.scale.turn_rate(s.velocity_m_per_s)

    # ------------------------------------------------------------------ host frames
    def handle(self, frame: p.Parsed, t_s: float) -> list[tuple[int, p.Res, float]]:
        """A parsed host frame at ``t_s``; the values its query asks for (``[]``: none)."""
        writes = frame.writes
        if p.Reg.MODE in writes:
            self._mode(int(writes[p.Reg.MODE]), writes, t_s)
        return [(reg, res, v) for reg, res in frame.reads
                if (v := self._register(reg)) is not None]

    def _mode(self, mode: int, writes: dict[int, float | int], t_s: float) -> None:
        self.commands += 1
        if mode == p.Mode.STOPPED:
            self.mode, self.fault, self.registers = p.Mode.STOPPED, 0, {}
            return
        if mode != p.Mode.POSITION:
            self.unsupported += 1
            return
        if self.mode in (p.Mode.TIMEOUT, p.Mode.FAULT):
            return  # latched: only a stop leaves it
        regs = {int(r): float(v) for r, v in _DEFAULTS.items()}
        regs[p.Reg.COMMAND_MAXIMUM_TORQUE] = self.mo.max_torque_nm
        given = {int(r): float(v) for r, v in writes.items()
                 if p.Reg.COMMAND_POSITION <= r <= p.Reg.COMMAND_TIMEOUT}
        timeout = regs[p.Reg.COMMAND_TIMEOUT] = given.pop(p.Reg.COMMAND_TIMEOUT, 0.0)
        # NaN / infinity is "unset": the default (a NaN position holds the present one)
        regs.update({r: v for r, v in given.items() if math.isfinite(v)})
        if not math.isfinite(given.get(p.Reg.COMMAND_POSITION, 0.0)):
            regs[p.Reg.COMMAND_POSITION] = self.pos_rev()
        # the watchdog: 0 the configured default, NaN (or negative) none
        self.timeout_s = DEFAULT_TIMEOUT_S if timeout == 0.0 else \
            timeout if math.isfinite(timeout) and timeout > 0 else math.inf
        self.registers, self.mode, self.fed_s = regs, p.Mode.POSITION, t_s

    def fail(self, code: int) -> None:
        """A fault (a register 0x00f code, e.g. 33 motor driver fault): mode 1 until a stop."""
        self.mode, self.fault = p.Mode.FAULT, code

    def check(self, t_s: float) -> None:
        """The watchdog: in position mode, ``timeout`` after the last command -> mode 11."""
        if self.mode == p.Mode.POSITION and t_s - self.fed_s > self.timeout_s + 1e-9:
            self.mode, self.latched_s = p.Mode.TIMEOUT, t_s

    # ------------------------------------------------------------------ the control loop
    def torque_nm(self) -> float:
        """The torque the controller applies from the state now (no side effect)."""
        mo = self.mo
        if self.mode == p.Mode.POSITION:
            r = self.registers
            return position_torque(
                mo.gains, position_rev=r[p.Reg.COMMAND_POSITION],
                velocity_rev_per_s=r[p.Reg.COMMAND_VELOCITY],
                feedforward_nm=r[p.Reg.COMMAND_FEEDFORWARD_TORQUE],
                kp_scale=r[p.Reg.COMMAND_KP_SCALE], kd_scale=r[p.Reg.COMMAND_KD_SCALE],
                maximum_torque_nm=min(r[p.Reg.COMMAND_MAXIMUM_TORQUE], mo.max_torque_nm),
                pos_rev=self.pos_rev(), vel_rev_per_s=self.vel_rev_per_s())
        if self.mode == p.Mode.TIMEOUT and mo.timeout_mode == p.Mode.ZERO_VELOCITY:
            return zero_velocity_torque(mo.gains.kd_nm_s_per_rev, self.vel_rev_per_s(),
                                        mo.timeout_max_torque_nm)
        return 0.0

    def force_n(self) -> float:
        """The loader force on the stick of :meth:`torque_nm` (the plant's sign)."""
        return self.scale.force(self.torque_nm())

    def control_period(self, t0_s: float, t1_s: float) -> None:
        """One control period ``[t0, t1)``: the watchdog, the torque from the state at
        ``t0``, then the stick under that torque held (ZOH)."""
        self.check(t0_s)
        self.stick = advance(self.stick, self.params, Drive(Law.force(self.force_n())),
                             self.pilot, t0_s, t1_s)

    # ------------------------------------------------------------------ what it says
    def _register(self, reg: int) -> float | None:
        if reg == p.Reg.MODE:
            return int(self.mode)
        if reg == p.Reg.POSITION:
            return self.pos_rev()
        if reg == p.Reg.VELOCITY:
            return self.vel_rev_per_s()
        if reg == p.Reg.TORQUE:
            return self.torque_nm()
        if reg == p.Reg.VOLTAGE:
            return SUPPLY_V
        if reg == p.Reg.TEMPERATURE:
            return TEMPERATURE_C
        if reg == p.Reg.FAULT:
            return self.fault
        return None

    def status(self) -> p.Status:
        return p.Status(int(self.mode), self.pos_rev(), self.vel_rev_per_s(), self.torque_nm(),
                        SUPPLY_V, TEMPERATURE_C, self.fault)
