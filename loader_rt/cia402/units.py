"""The units and factors of one CiA 402 axis: the drive's integers and the stick's SI.

* **position**: ``0x6064`` position actual value [increment] -> ``x = d inc m_inc``
  (``metres_per_increment``: the encoder's resolution through the arm and gearing);
* **velocity**: ``0x606C`` velocity actual value [the drive's velocity unit] ->
  ``x' = d v m_v`` (``velocity_m_per_s_per_unit``: increments/s on most drives, so the
  same factor as position, but a drive in rpm or 0.1 rpm has its own);
* **force**: the loader force on the stick ``F`` is the motor torque
  ``tau = -d F s / 2 pi`` (``metres_per_turn`` = s, the mapping of the ODrive link,
  :class:`loader_rt.drive_scale.DriveScale`), and the drive's torque objects
  (``0x6071`` target, ``0x6077`` actual, ``0x6072`` max) are per mille of the motor's
  rated torque ``0x6076`` [mNm]: ``permille = 1000 tau / tau_rated``.

``d`` is the direction (+1/-1: the motor turns positive when the stick moves +x).
Pure: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from loader_rt.drive_scale import DriveScale

INT16 = (-32768, 32767)
INT32 = (-(1 << 31), (1 << 31) - 1)


def _clamp(value: float, bounds: tuple[int, int]) -> int:
    lo, hi = bounds
    n = round(value)
    return lo if n < lo else hi if n > hi else n


@dataclass(frozen=True, slots=True)
class DriveUnits:
    """One axis's factors (module docstring)."""

    metres_per_increment: float
    velocity_m_per_s_per_unit: float
    metres_per_turn: float
    direction: int
    rated_torque_mnm: int
    scale: DriveScale = field(init=False, compare=False, repr=False)
    """The force <-> torque mapping (the ODrive link's, one rule)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", DriveScale(self.metres_per_turn, self.direction))

    @property
    def rated_torque_nm(self) -> float:
        return self.rated_torque_mnm * 1e-3

    # position and velocity
    def position_m(self, increments: int) -> float:
        return self.direction * increments * self.metres_per_increment

    def increments(self, x_m: float) -> int:
        return _clamp(self.direction * x_m / self.metres_per_increment, INT32)

    def velocity_m_per_s(self, units: int) -> float:
        return self.direction * units * self.velocity_m_per_s_per_unit

    def velocity_units(self, v_m_per_s: float) -> int:
        return _clamp(self.direction * v_m_per_s / self.velocity_m_per_s_per_unit, INT32)

    # torque
    def permille_of_torque(self, torque_nm: float) -> float:
        return 1e3 * torque_nm / self.rated_torque_nm

    def permille(self, force_n: float) -> int:
        """``0x6071`` for the loader force ``force_n`` (rounded, int16)."""
        return _clamp(self.permille_of_torque(self.scale.torque(force_n)), INT16)

    def torque_nm(self, permille: float) -> float:
        return permille * self.rated_torque_nm * 1e-3

    def force_n(self, permille: float) -> float:
        """The loader force on the stick of a torque in per mille (0x6071 / 0x6077)."""
        return self.scale.force(self.torque_nm(permille))


__all__ = ["INT16", "INT32", "DriveUnits"]
