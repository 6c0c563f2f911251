"""Faults injected into the emulated ODrive from the command line (``loader-rt plant
--protocol odrive --drive-fault KIND@SECONDS``): test rigs and the cross-process drive
campaign (``tools/drive_campaign.py``) rehearse what a real drive does.

KIND is one of ODrive's axis-error names (``DRV_FAULT``, ``MOTOR_OVER_TEMP`` ...: the
drive raises that bit and disarms, as :meth:`EmulatedOdrive.fail` does), or
``heartbeat-lost`` / ``estimates-lost`` (from then on the drive sends no Heartbeat, or
no Get_Encoder_Estimates and Get_Torques: a cut wire, a drive reset to other rates).
SECONDS count from the emulated drive's first sample.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from loader_rt.config import Profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis
from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import odrive_config
from loader_rt.plant.odrive_node import EmulatedOdrive
from loader_rt.plant.sensor import split_timed

SILENCED: dict[str, frozenset[p.Cmd]] = {
    "heartbeat-lost": frozenset({p.Cmd.HEARTBEAT}),
    "estimates-lost": frozenset({p.Cmd.GET_ENCODER_ESTIMATES, p.Cmd.GET_TORQUES}),
}
"""The message-loss kinds and the drive messages they stop."""

ERROR_NAMES = frozenset(name for names in p.AXIS_ERRORS.values() for name in names.values())
"""Every axis-error name of either firmware."""


@dataclass
class DriveFault:
    """One injected fault (see the module docstring), bound to a drive by :meth:`bind`."""

    kind: str
    at_s: float
    _drive: EmulatedOdrive | None = field(default=None, repr=False)
    _raised: bool = field(default=False, repr=False)
    _axes: tuple[Axis, ...] = field(default=(), repr=False)

    def check(self, profile: Profile, axes: Iterable[Axis]) -> None:
        """Refuse (one line, before anything opens) an error name the firmware of one of
        ``axes`` does not have."""
        if self.kind in SILENCED:
            return
        config = odrive_config(profile)
        for ax in axes:
            firmware = config.axes[ax].firmware
            if self.kind not in p.AXIS_ERRORS[firmware].values():
                raise ConfigError(f"--drive-fault {self.kind}: not an axis error of ODrive "
                                  f"firmware {firmware.value} (axis {ax.label})")

    def bind(self, drive: EmulatedOdrive, axes: Iterable[Axis]) -> None:
        """Arm the fault on ``drive`` (its ``axes``; :meth:`check` them first)."""
        self._drive, self._axes = drive, tuple(axes)

    def _due(self, now_s: float) -> bool:
        return self._drive is not None and self._drive.plant_time(now_s) >= self.at_s - 1e-12

    def silence(self, now_s: float, _axis: Axis, cmd: p.Cmd) -> bool:
        """The :data:`~loader_rt.plant.odrive_node.SilenceHook`: drop the lost messages."""
        return cmd in SILENCED.get(self.kind, ()) and self._due(now_s)

    def after_sample(self, now_s: float) -> None:
        """Raise the error bit once, at the first sample at or after ``at_s``."""
        if self.kind in SILENCED or self._raised or not self._due(now_s):
            return
        assert self._drive is not None
        for ax in self._axes:
            firmware = self._drive.drive(ax).od.firmware
            bit = next(b for b, n in p.AXIS_ERRORS[firmware].items() if n == self.kind)
            self._drive.fail(ax, bit)
        self._raised = True


def parse_drive_fault(spec: str) -> DriveFault:
    """``KIND@SECONDS`` (``DRV_FAULT@2``, ``heartbeat-lost@1.5``); one-line ConfigError."""
    kind, at_s = split_timed(spec, "--drive-fault", SILENCED.keys() | ERROR_NAMES,
                             "an ODrive axis error (DRV_FAULT, MOTOR_OVER_TEMP ...) or one "
                             f"of {', '.join(SILENCED)}")
    return DriveFault(kind, at_s)


__all__ = ["ERROR_NAMES", "SILENCED", "DriveFault", "parse_drive_fault"]
