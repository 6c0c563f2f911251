"""The dms-pitch-cia402 profile to change and load, and a lockstep bench: the feel loop
with the CiA 402 link (as the daemon builds it) and the emulated drive on one
in-process bus, on a simulated clock (frames at T, drive samples at 1024 Hz; the drive
samples the frame instant right after the frame's SYNC, as ``run --sim`` does)."""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.config import BusConfig, Profile, from_dict, load_profile
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis
from loader_rt.plant.cia402_node import EmulatedCia402
from loader_rt.runtime.cia402_link import Cia402Link
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.links import open_link
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameTick

NAME = "dms-pitch-cia402"
_ids = itertools.count()


def base() -> dict[str, Any]:
    """The built-in dms-pitch-cia402 profile as a TOML table (to change and load)."""
    return tomllib.loads(resources.files("loader_rt.profiles").joinpath(f"{NAME}.toml")
                         .read_text())


def profile(**drive: Any) -> Profile:
    """dms-pitch-cia402 with its pitch drive's ``[cia402.axes.pitch]`` keys changed."""
    data = base()
    data["cia402"]["axes"]["pitch"].update(drive)
    return from_dict(data)


def inproc(name: str) -> BusConfig:
    return BusConfig(interface="loader-rt-inproc", channel=f"{name}-{next(_ids)}",
                     kwargs=(("preserve_timestamps", True),))


class Lockstep:
    """FeelLoop + Cia402Link + EmulatedCia402 on a simulated clock (module docstring)."""

    def __init__(self, prof: Profile | None = None, **drive_kwargs: Any) -> None:
        prof = prof or load_profile(NAME)
        cfg = inproc("cia402-loop")
        self.channel = cfg.channel
        self.buses = [open_bus(cfg) for _ in range(3)]
        self.clock = SimulatedClock()
        self.drive = EmulatedCia402(prof, self.buses[1], time_origin_s=0.0, **drive_kwargs)
        self.period_s, self.dt = prof.period_s, prof.loader.sample_period_s
        self.n = self.k = 0
        self.host_alive = True
        try:
            link = open_link(prof, self.buses[0], now=self.clock.now, wall_clock=self.clock.now,
                             peer=self.drive.serve)
        except Exception:
            self.close()
            raise
        assert isinstance(link, Cia402Link)
        self.link = link
        self.loop = FeelLoop(prof, self.buses[0], clock=self.clock, link=link,
                             after_publish=lambda t: self._samples(t, inclusive=True))

    def close(self) -> None:
        for bus in self.buses:
            shutdown_bus(bus)

    @property
    def phase(self) -> Phase:
        return self.loop.axes[Axis.PITCH].sup.phase

    @property
    def axis(self) -> Any:
        return self.drive.drive(Axis.PITCH)

    def _samples(self, until_s: float, *, inclusive: bool) -> None:
        while (t := self.k * self.dt) < until_s - 1e-9 or (inclusive and t <= until_s + 1e-9):
            self.clock.set(max(t, self.clock.now()))
            self.drive.sample(t)
            self.k += 1

    def frame(self) -> None:
        deadline = self.n * self.period_s
        self._samples(deadline, inclusive=False)
        self.clock.set(deadline)
        if self.host_alive:
            self.loop.frame(FrameTick(self.n, deadline, deadline, 0))
        else:
            self._samples(deadline, inclusive=True)
        self.n += 1

    def until(self, cond: Callable[[], bool], frames: int = 200) -> int:
        """Frames run until ``cond`` (at most ``frames``); the count."""
        for i in range(frames):
            if cond():
                return i
            self.frame()
        raise AssertionError(f"not within {frames} frames (phase {self.phase.value})")

    def engage(self) -> None:
        self.until(lambda: self.loop.confirmed)
        assert self.axis.enabled
