"""The ODrive lockstep bench: the emulated ODrive (drive samples every 1 ms) behind the
ODrive link (tests/drive_bench.py; a helper, not a test module)."""

from __future__ import annotations

from typing import Any

from drive_bench import Lockstep as DriveLockstep

from loader_rt.config import Profile
from loader_rt.messages import Axis
from loader_rt.plant.odrive_drive import DriveWatchdog
from loader_rt.plant.odrive_node import EmulatedOdrive, SilenceHook
from loader_rt.plant.process import SampleHook
from loader_rt.runtime.odrive_link import OdriveLink


class Lockstep(DriveLockstep[EmulatedOdrive, OdriveLink]):
    """FeelLoop + OdriveLink + EmulatedOdrive; ``silence`` and ``watchdog`` (the pitch
    drive's own, read over SDO) go to the emulated drive."""

    bus_name = "odemu-loop"
    link_type = OdriveLink

    def _emulate(self, prof: Profile, bus: Any, *, silence: SilenceHook | None = None,
                 watchdog: DriveWatchdog | None = None,
                 after_sample: SampleHook | None = None) -> EmulatedOdrive:
        return EmulatedOdrive(prof, bus, stamped=True, silence=silence, time_origin_s=0.0,
                              watchdog=None if watchdog is None else {Axis.PITCH: watchdog},
                              after_sample=after_sample)

    def _engaged(self) -> bool:
        return bool(self.axis.armed)

    @property
    def axis(self) -> Any:
        return self.drive.drive(Axis.PITCH)
