"""The moteus test bench: FeelLoop with the moteus link (as the daemon builds it) and
the emulated moteus on one in-process CAN FD bus, a simulated clock, frames at T and
controller samples at the profile's sample period (a helper, not a test module)."""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.config import BusConfig, Profile
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis
from loader_rt.plant.moteus_drive import EmulatedController
from loader_rt.plant.moteus_node import EmulatedMoteus, ReplySilence
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.links import open_link
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.moteus_link import MoteusLink
from loader_rt.runtime.scheduler import FrameTick

_ids = itertools.count()


def base() -> dict[str, Any]:
    """The built-in dms-pitch-moteus profile as a TOML table (to change and load)."""
    text = resources.files("loader_rt.profiles").joinpath("dms-pitch-moteus.toml").read_text()
    return tomllib.loads(text)


class Lockstep:
    def __init__(self, prof: Profile, *, silence: ReplySilence | None = None) -> None:
        cfg = BusConfig(interface="loader-rt-inproc", channel=f"moteus-loop-{next(_ids)}",
                        fd=True, kwargs=(("preserve_timestamps", True),))
        self.buses = [open_bus(cfg) for _ in range(3)]
        self.clock = SimulatedClock()
        link = open_link(prof, self.buses[0], now=self.clock.now, wall_clock=self.clock.now)
        assert isinstance(link, MoteusLink)
        self.link = link
        self.loop = FeelLoop(prof, self.buses[0], clock=self.clock, link=link)
        self.moteus = EmulatedMoteus(prof, self.buses[1], stamped=True, silence=silence,
                                     time_origin_s=0.0)
        self.period_s, self.dt = prof.period_s, prof.loader.sample_period_s
        self.n = self.k = 0
        self.host_alive = True

    def close(self) -> None:
        for bus in self.buses:
            shutdown_bus(bus)

    @property
    def phase(self) -> Phase:
        return self.loop.axes[Axis.PITCH].sup.phase

    @property
    def ctrl(self) -> EmulatedController:
        return self.moteus.controller(Axis.PITCH)

    def _samples(self, until_s: float, *, inclusive: bool) -> None:
        while (t := self.k * self.dt) < until_s - 1e-9 or (inclusive and t <= until_s + 1e-9):
            self.clock.set(max(t, self.clock.now()))
            self.moteus.sample(t)
            self.k += 1

    def frame(self) -> None:
        deadline = self.n * self.period_s
        self._samples(deadline, inclusive=False)
        self.clock.set(deadline)
        if self.host_alive:
            self.loop.frame(FrameTick(self.n, deadline, deadline, 0))
            self.loop.flush()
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
        assert self.ctrl.mode == 10
