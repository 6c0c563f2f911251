"""One emulated CiA 402 servo drive in cyclic synchronous torque mode, with the stick
the project already models behind it.

The stick is the plant's own (:func:`loader_rt.plant.dynamics.advance` with the
profile's :class:`~loader_rt.plant.hardware.PlantParams`: mass, its own damping, end
stops, friction); what acts on it is the drive's torque, held between two SYNCs:

* **the state machine** (CiA 402-2, figure 11, :func:`loader_rt.cia402.objects.transition`):
  SWITCH ON DISABLED at power-up; the controlword walks it to OPERATION ENABLED; a
  fault (:meth:`EmulatedDrive.fail`) goes to FAULT with its error code (0x603F) and
  leaves it only on a rising edge of controlword bit 7 (fault reset); a quick stop
  (controlword, or the heartbeat consumer's loss reaction 0x6007 = 3) to QUICK STOP
  ACTIVE, left by ENABLE OPERATION or DISABLE VOLTAGE;
* **torque**: only in OPERATION ENABLED with modes of operation 10 (CST) does the drive
  apply torque: the latched target torque (0x6071, per mille of the rated torque
  0x6076) clamped to the max torque (0x6072), an ideal current loop (its bandwidth far
  above the stick's). Everywhere else no torque (quick stop in CST: torque off);
* **SYNC**: :meth:`EmulatedDrive.sync` latches the RPDO's controlword and target
  torque, applied from this instant, and samples the actual values (position 0x6064
  in increments, velocity 0x606C, torque actual 0x6077: the torque applied from this
  SYNC): the host's command of frame n acts from SYNC n + 1 on the state of SYNC n,
  the paper's one-frame delay.

Pure: values in, values out, no bus, no clock, no CANopen stack (the node,
:mod:`loader_rt.plant.cia402_node`, gives the times and speaks CANopen).
"""

from __future__ import annotations

from typing import NamedTuple

from loader_rt.cia402.config import Cia402Axis
from loader_rt.cia402.objects import (
    CYCLIC_SYNCHRONOUS_TORQUE,
    Command,
    State,
    command_of,
    statusword,
    transition,
)
from loader_rt.cia402.units import INT16
from loader_rt.plant.dynamics import PilotForce, PlantParams, PlantState, advance
from loader_rt.plant.held import HeldMaps
from loader_rt.plant.law import Drive, Law

__all__ = ["DEFAULT_MAX_TORQUE_PERMILLE", "Actuals", "EmulatedDrive"]

DEFAULT_MAX_TORQUE_PERMILLE = 1000
"""0x6072 at power-up (the EDS default): a host that never sets it gets the rated torque."""


class Actuals(NamedTuple):
    """What the drive's TPDOs carry, sampled at one SYNC."""

    statusword: int
    position_inc: int
    velocity_units: int
    torque_permille: int
    mode_display: int


class EmulatedDrive:
    """One CiA 402 drive with its stick (see the module docstring).

    Parameters
    ----------
    cfg
        The axis's drive as the profile declares it (units, node id).
    params
        The stick's hardware (:meth:`PlantParams.from_config`), its own damping kept (a
        drive in torque mode renders none), no law force limit (0x6072 clamps).
    pilot
        The pilot's force on the stick.
    rated_torque_mnm
        The motor's rated torque (0x6076) as the drive holds it (default: the profile's).
    """

    def __init__(self, cfg: Cia402Axis, params: PlantParams, pilot: PilotForce, *,
                 rated_torque_mnm: int | None = None) -> None:
        self.cfg, self.params, self.pilot = cfg, params, pilot
        self.units = cfg.units
        self.rated_torque_mnm = rated_torque_mnm or cfg.units.rated_torque_mnm
        self.state = State.SWITCH_ON_DISABLED
        self.mode = 0
        self.max_torque_permille = DEFAULT_MAX_TORQUE_PERMILLE
        self.target_permille = 0
        self.error_code = 0
        self.controlword = 0
        self.stick = PlantState()
        self.faulted_s: float | None = None
        self.quick_stopped_s: float | None = None
        """When the drive last entered QUICK STOP ACTIVE (its clock)."""

    # ------------------------------------------------------------------ the word
    @property
    def enabled(self) -> bool:
        """Applying torque (OPERATION ENABLED in CST)."""
        return self.state is State.OPERATION_ENABLED and self.mode == CYCLIC_SYNCHRONOUS_TORQUE

    def statusword(self) -> int:
        return statusword(self.state)

    def torque_permille(self) -> int:
        """The torque applied now (0 unless :attr:`enabled`)."""
        if not self.enabled:
            return 0
        lim = min(self.max_torque_permille, INT16[1])
        t = self.target_permille
        return lim if t > lim else -lim if t < -lim else t

    def force_n(self) -> float:
        """The loader force on the stick of :meth:`torque_permille` (the plant's sign),
        through the drive's own rated torque."""
        return self.units.scale.force(self.torque_permille() * self.rated_torque_mnm * 1e-6)

    def actuals(self) -> Actuals:
        s, u = self.stick, self.units
        velocity = 0.0 if s.stuck else s.velocity_m_per_s
        return Actuals(self.statusword(), u.increments(s.position_m), u.velocity_units(velocity),
                       self.torque_permille(), self.mode)

    # ------------------------------------------------------------------ the host's word
    def command(self, controlword: int, t_s: float) -> None:
        """A controlword received (by SYNC-latched RPDO or SDO) at ``t_s``."""
        cmd = command_of(controlword)
        if cmd is Command.FAULT_RESET and self.controlword & 0x80:
            cmd = None  # bit 7 held: no new edge
        self.controlword = controlword
        self._enter(transition(self.state, cmd), t_s)

    def sync(self, controlword: int | None, target_permille: int | None, t_s: float) -> Actuals:
        """One SYNC at ``t_s``: the RPDO's values latched, then the actuals sampled (the
        stick at the SYNC, the torque applied from it: an ideal current loop)."""
        if target_permille is not None:
            self.target_permille = target_permille
        if controlword is not None:
            self.command(controlword, t_s)
        return self.actuals()

    def _enter(self, state: State, t_s: float | None) -> None:
        if state is State.QUICK_STOP_ACTIVE and self.state is not state:
            self.quick_stopped_s = t_s
        if state is State.SWITCH_ON_DISABLED and self.state is State.FAULT:
            self.error_code = 0
        self.state = state

    def fail(self, code: int, t_s: float | None = None) -> None:
        """A fault with error code ``code`` (0x603F) at ``t_s``: torque off, FAULT."""
        self.error_code = code
        self.faulted_s = t_s
        self.state = State.FAULT

    def quick_stop(self, t_s: float) -> None:
        """The quick stop function (the heartbeat consumer's loss reaction 0x6007 = 3)."""
        self._enter(transition(self.state, Command.QUICK_STOP), t_s)

    def disable_voltage(self, t_s: float) -> None:
        self._enter(transition(self.state, Command.DISABLE_VOLTAGE), t_s)

    # ------------------------------------------------------------------ the stick
    def advance(self, t0_s: float, t1_s: float, maps: HeldMaps | None = None) -> None:
        """The stick from ``t0_s`` to ``t1_s`` under the torque held (ZOH); ``maps``: the
        owner's held-law maps (the inner steps of a settled sample as one map)."""
        self.stick = advance(self.stick, self.params, Drive(Law.force(self.force_n())),
                             self.pilot, t0_s, t1_s, maps)
