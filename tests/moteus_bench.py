"""The moteus lockstep bench: the emulated moteus (controller samples at the profile's
sample period) behind the moteus link on an in-process CAN FD bus (tests/drive_bench.py;
a helper, not a test module)."""

from __future__ import annotations

from typing import Any

from drive_bench import Lockstep as DriveLockstep
from drive_bench import profile_table

from loader_rt.config import Profile
from loader_rt.messages import Axis
from loader_rt.plant.moteus_drive import EmulatedController
from loader_rt.plant.moteus_node import EmulatedMoteus, ReplySilence
from loader_rt.plant.process import SampleHook
from loader_rt.runtime.moteus_link import MoteusLink


def base() -> dict[str, Any]:
    """The built-in dms-pitch-moteus profile as a TOML table (to change and load)."""
    return profile_table("dms-pitch-moteus")


class Lockstep(DriveLockstep[EmulatedMoteus, MoteusLink]):
    """FeelLoop + MoteusLink + EmulatedMoteus; ``silence`` goes to the emulated moteus."""

    bus_name = "moteus-loop"
    fd = True
    link_type = MoteusLink

    def _emulate(self, prof: Profile, bus: Any, *, silence: ReplySilence | None = None,
                 after_sample: SampleHook | None = None) -> EmulatedMoteus:
        return EmulatedMoteus(prof, bus, stamped=True, silence=silence, time_origin_s=0.0,
                              after_sample=after_sample)

    def _engaged(self) -> bool:
        return bool(self.ctrl.mode == 10)

    @property
    def ctrl(self) -> EmulatedController:
        return self.drive.controller(Axis.PITCH)
