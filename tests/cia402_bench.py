"""The dms-pitch-cia402 profile to change and load, and the CiA 402 lockstep bench: the
emulated drive (samples at 1024 Hz) behind the CiA 402 link, its start-up SDO answered
in-process; the drive samples the frame instant right after the frame's SYNC, as
``run --sim`` does (tests/drive_bench.py; a helper, not a test module)."""

from __future__ import annotations

from typing import Any

from drive_bench import Lockstep as DriveLockstep
from drive_bench import inproc, profile_table, profile_with

from loader_rt.config import Profile, load_profile
from loader_rt.messages import Axis
from loader_rt.plant.cia402_node import EmulatedCia402
from loader_rt.runtime.cia402_link import Cia402Link

NAME = "dms-pitch-cia402"
__all__ = ["NAME", "Lockstep", "base", "inproc", "profile"]


def base() -> dict[str, Any]:
    """The built-in dms-pitch-cia402 profile as a TOML table (to change and load)."""
    return profile_table(NAME)


def profile(**drive: Any) -> Profile:
    """dms-pitch-cia402 with its pitch drive's ``[cia402.axes.pitch]`` keys changed."""
    return profile_with(NAME, "cia402", **drive)


class Lockstep(DriveLockstep[EmulatedCia402, Cia402Link]):
    """FeelLoop + Cia402Link + EmulatedCia402 (dms-pitch-cia402 unless ``prof``); the
    keyword arguments go to the emulated drive."""

    bus_name = "cia402-loop"
    link_type = Cia402Link
    sample_on_sync = True
    peer = True

    def __init__(self, prof: Profile | None = None, **drive_kwargs: Any) -> None:
        super().__init__(prof or load_profile(NAME), **drive_kwargs)

    def _emulate(self, prof: Profile, bus: Any, **kwargs: Any) -> EmulatedCia402:
        return EmulatedCia402(prof, bus, time_origin_s=0.0, **kwargs)

    def _engaged(self) -> bool:
        return bool(self.axis.enabled)

    @property
    def axis(self) -> Any:
        return self.drive.drive(Axis.PITCH)
