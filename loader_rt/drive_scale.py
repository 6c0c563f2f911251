"""The mechanical mapping of a drive's axis to the stick, the one rule the drive links
share (ODrive, moteus, CiA 402): with ``s`` metres of grip per motor turn and direction
``d``, position ``p = d x / s + zero`` [turn], torque ``= -d F s / 2 pi`` [Nm], and the
law's ``K_rot = K s^2 / 2 pi`` [Nm/turn], ``b_rot = b s^2 / 2 pi`` [Nm/(turn/s)]."""

from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class DriveScale:
    """The mechanical mapping of one axis: metres per turn, direction, zero."""

    metres_per_turn: float
    direction: int = 1
    zero_turns: float = 0.0

    def turns(self, x_m: float) -> float:
        """Motor position [turn] of a stick position [m]."""
        return self.direction * x_m / self.metres_per_turn + self.zero_turns

    def metres(self, p_turns: float) -> float:
        """Stick position [m] of a motor position [turn]."""
        return self.direction * (p_turns - self.zero_turns) * self.metres_per_turn

    def speed(self, v_turns_per_s: float) -> float:
        """Stick velocity [m/s] of a motor velocity [turn/s]."""
        return self.direction * v_turns_per_s * self.metres_per_turn

    def turn_rate(self, v_m_per_s: float) -> float:
        """Motor velocity [turn/s] of a stick velocity [m/s]."""
        return self.direction * v_m_per_s / self.metres_per_turn

    def torque(self, force_n: float) -> float:
        """Motor torque [Nm] for the loader force ``force_n`` on the stick."""
        return -self.direction * force_n * self.metres_per_turn / TWO_PI

    def force(self, torque_nm: float) -> float:
        """Loader force on the stick [N] of a motor torque [Nm]."""
        return -self.direction * torque_nm * TWO_PI / self.metres_per_turn

    def k_rot(self, k_n_per_m: float) -> float:
        """``K s^2 / 2 pi`` [Nm/turn]."""
        return k_n_per_m * self.metres_per_turn ** 2 / TWO_PI

    def b_rot(self, b_n_s_per_m: float) -> float:
        """``b s^2 / 2 pi`` [Nm/(turn/s)]."""
        return b_n_s_per_m * self.metres_per_turn ** 2 / TWO_PI


__all__ = ["TWO_PI", "DriveScale"]
