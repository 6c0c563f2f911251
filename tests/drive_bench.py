"""The lockstep bench shared by the drive-link tests (a helper, not a test module):
FeelLoop with a drive's link (as the daemon builds it) and the emulated drive on one
in-process bus, a simulated clock, frames at T and drive samples at the profile's sample
period. Each protocol's bench (``odrive_bench``, ``moteus_bench``, ``cia402_bench``) says
which emulated drive, its link, and when the drive samples the frame instant.

Also the profile tables the drive tests change and load, and the checks the drives'
fault rows and mode switches share."""

from __future__ import annotations

import asyncio
import itertools
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any, Generic, TypeVar

import pytest
from conftest import refused

from loader_rt.analysis import Loop, sampled_stick_mode
from loader_rt.bus import Frame, open_bus, shutdown_bus
from loader_rt.config import BusConfig, Profile, from_dict
from loader_rt.feel.supervision import EventKind, Phase
from loader_rt.messages import Axis, CommandMode
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.links import open_link
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameTick

D = TypeVar("D")
"""The emulated drive node."""
L = TypeVar("L")
"""The host's link to it."""

_ids = itertools.count()

M, K, B_HW = 1.042, 1751.26, 171.04
"""The DMS pitch stick of the drive profiles: mass (kg), the feel's gradient (N/m), its
own damping (N s/m)."""


def profile_table(name: str) -> dict[str, Any]:
    """The built-in profile ``name`` as a TOML table (to change and load)."""
    return tomllib.loads(resources.files("loader_rt.profiles").joinpath(f"{name}.toml")
                         .read_text())


def profile_with(name: str, protocol: str, **drive: Any) -> Profile:
    """Profile ``name`` with its pitch drive's ``[<protocol>.axes.pitch]`` keys changed."""
    data = profile_table(name)
    data[protocol]["axes"]["pitch"].update(drive)
    return from_dict(data)


def inproc(name: str, *, fd: bool = False) -> BusConfig:
    """A fresh in-process bus (its own channel), frames stamped with the sender's time."""
    return BusConfig(interface="loader-rt-inproc", channel=f"{name}-{next(_ids)}", fd=fd,
                     kwargs=(("preserve_timestamps", True),))


class Lockstep(Generic[D, L]):
    """FeelLoop + a drive link + its emulated drive on a simulated clock (module
    docstring). A protocol's bench sets the class attributes and the two hooks."""

    bus_name: str
    """The in-process channel's prefix."""
    fd: bool = False
    link_type: type[L]
    sample_on_sync: bool = False
    """True: the drive samples the frame instant right after the frame's publish (the
    SYNC), as ``run --sim`` does; False: after the frame's commands are flushed."""
    peer: bool = False
    """The link answers its start-up through the drive's ``serve`` (in-process SDO)."""

    def __init__(self, prof: Profile, **drive_kwargs: Any) -> None:
        cfg = inproc(self.bus_name, fd=self.fd)
        self.channel = cfg.channel
        self.buses = [open_bus(cfg) for _ in range(3)]
        self.clock = SimulatedClock()
        self.period_s, self.dt = prof.period_s, prof.loader.sample_period_s
        self.n = self.k = 0
        self.host_alive = True
        try:
            self.drive: D = self._emulate(prof, self.buses[1], **drive_kwargs)
            link = open_link(prof, self.buses[0], now=self.clock.now,
                             wall_clock=self.clock.now,
                             peer=self.drive.serve if self.peer else None)  # type: ignore[attr-defined]
        except Exception:
            self.close()
            raise
        assert isinstance(link, self.link_type)
        self.link: L = link
        after = (lambda t: self._samples(t, inclusive=True)) if self.sample_on_sync else None
        self.loop = FeelLoop(prof, self.buses[0], clock=self.clock, link=link,
                             after_publish=after)

    def _emulate(self, prof: Profile, bus: Any, **kwargs: Any) -> D:
        """The emulated drive on ``bus``, its clock starting at 0."""
        raise NotImplementedError

    def _engaged(self) -> bool:
        """The drive renders the feel (what :meth:`engage` checks once confirmed)."""
        raise NotImplementedError

    def close(self) -> None:
        for bus in self.buses:
            shutdown_bus(bus)

    @property
    def phase(self) -> Phase:
        return self.loop.axes[Axis.PITCH].sup.phase

    def _samples(self, until_s: float, *, inclusive: bool) -> None:
        while (t := self.k * self.dt) < until_s - 1e-9 or (inclusive and t <= until_s + 1e-9):
            self.clock.set(max(t, self.clock.now()))
            self.drive.sample(t)  # type: ignore[attr-defined]
            self.k += 1

    def frame(self) -> None:
        deadline = self.n * self.period_s
        self._samples(deadline, inclusive=False)
        self.clock.set(deadline)
        if self.host_alive:
            self.loop.frame(FrameTick(self.n, deadline, deadline, 0))
            if not self.sample_on_sync:
                self.loop.flush()
        self._samples(deadline, inclusive=True)  # done already if sampled on the SYNC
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
        assert self._engaged()


# ------------------------------------------------------------------ shared checks
def step_run(prof: Profile, *, duration_s: float = 3.0) -> tuple[Daemon, dict[str, Any]]:
    """``run --sim`` on the simulated clock under the pilot's 20 N step: the daemon (its
    world and loop) and its summary."""
    daemon = Daemon(prof, RunOptions(sim=True, simulated_clock=True, duration_s=duration_s,
                                     pilot="step:20"), say=lambda text: None)
    return daemon, asyncio.run(daemon.run())


def legacy_is_papers_half_frequency(pitch: dict[str, Any]) -> None:
    """A summary's pitch axis in legacy force mode at T = 1/32 s with the DMS's own
    171 N s/m: the paper's 0.51, and the sampled-data analysis' closed-loop pole of the
    same loop (one-frame delay, zero-order hold)."""
    assert pitch["frequency_ratio"] == pytest.approx(0.51, abs=0.03)
    mode = sampled_stick_mode(Loop(M, B_HW, K, 1 / 32))
    assert pitch["omega_n"] == pytest.approx(float(mode.omega_n_rad_per_s), rel=0.01)
    assert pitch["zeta"] == pytest.approx(float(mode.zeta), abs=0.02)


def state_lost_is_safe_within_three_frames(bench: Lockstep[Any, Any], cut: list[float]) -> None:
    """Engaged, then the drive's state stops (``cut[0]``, read by the bench's silence
    hook, set to the next drive sample): SAFE within three frames, on STATE_LOST alone."""
    bench.engage()
    for _ in range(5):
        bench.frame()
    cut[0] = bench.clock.now() + 1e-6  # from the next drive sample on
    n = len(bench.loop.events)
    frames = bench.until(lambda: bench.phase is Phase.SAFE, 10)
    assert frames <= 3, frames
    assert [e.kind for e in list(bench.loop.events)[n:]] == [EventKind.STATE_LOST]


def fault_is_latched(bench: Lockstep[Any, Any], code: int, named: str, *, frames: int) -> None:
    """Engaged, then the drive faults with ``code``: the safe law at once; under the
    shipped policy (3 attempts, rearm_latched = false) a drive's own fault is not re-armed
    by an attempt: LATCHED once the recovery hold has passed, the fault ``named`` and
    REARM_HELD said, and still LATCHED ``frames`` later (nothing re-arms by itself)."""
    bench.engage()
    bench.drive.fail(Axis.PITCH, code)  # type: ignore[attr-defined]
    assert bench.until(lambda: bench.phase is Phase.SAFE, 10) <= 3
    assert bench.loop.supervision.rearm_attempts == 3
    hold_frames = math.ceil(bench.loop.supervision.recover_hold_s / bench.period_s)
    bench.until(lambda: bench.phase is Phase.LATCHED, hold_frames + 3)
    assert any(named in e.detail for e in bench.loop.events)
    assert EventKind.REARM_HELD in [e.kind for e in bench.loop.events]
    for _ in range(frames):
        bench.frame()
    assert bench.phase is Phase.LATCHED


def rearm(bench: Lockstep[Any, Any]) -> None:
    """The operator's re-arm (SIGUSR1's path): confirmed again within 100 frames."""
    bench.loop.request_rearm()
    bench.until(lambda: bench.loop.confirmed, 100)


def foreign_sender_is_detected(bench: Lockstep[Any, Any], frame: Frame) -> None:
    """Engaged, then a second host sends ``frame`` on our command id: counted once as a
    foreign sender, SAFE, FOREIGN_SENDER said."""
    bench.engage()
    bench.buses[2].send(frame)
    bench.frame()
    bench.frame()
    assert bench.link.axes[Axis.PITCH].foreign_count == 1  # type: ignore[attr-defined]
    assert bench.phase is Phase.SAFE
    assert EventKind.FOREIGN_SENDER in [e.kind for e in bench.loop.events]


SWITCH_AT_S = 1.6


def mode_switch_steps(prof: Profile, *, duration_s: float) -> tuple[float, float]:
    """A simulated run under a moving pilot (sine 10 N at 1 Hz) that switches the command
    mode at 1.6 s: the largest frame step of the loader's force in the switch frame (its
    event's time) and the three after it (the blend's offset removed), and the
    reference, legacy's own largest frame step on the legacy side of that window, from
    0.55 s (engaged and settled) before it, or to the end after it (a held force command
    steps every frame under a moving pilot)."""
    options = RunOptions(sim=True, simulated_clock=True, duration_s=duration_s,
                         pilot="sine:10@1.0", switch_mode_at_s=SWITCH_AT_S)
    daemon = Daemon(prof, options, say=lambda text: None)
    summary = asyncio.run(daemon.run())
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    (switched_s,) = [e["t_s"] for e in summary["events"] if "bumpless" in e["event"]]
    assert SWITCH_AT_S <= switched_s <= SWITCH_AT_S + 2 * prof.period_s
    assert daemon.world is not None
    tr = daemon.world.traces[Axis.PITCH]
    jumps = [(t, abs(b - a)) for t, (a, b) in
             zip(tr.time_s[1:], itertools.pairwise(tr.force_n), strict=False)]
    window = (switched_s - 1e-9, switched_s + 4 * prof.period_s)
    legacy = (0.55, window[0]) if prof.mode is CommandMode.LEGACY else (window[1], duration_s)
    around = [j for t, j in jumps if window[0] <= t < window[1]]
    steps = [j for t, j in jumps if legacy[0] <= t < legacy[1]]
    assert around and steps
    return max(around), max(steps)


def refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                        command: list[str], profile: str, line: str, bad: str) -> str:
    """``loader-rt <command> --config`` with the built-in ``profile``'s ``line`` (which
    must be in it) changed to ``bad``: exit 2 before a bus opens, one line on stderr;
    that line."""
    text = resources.files("loader_rt.profiles").joinpath(f"{profile}.toml").read_text()
    assert line in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(line, bad))
    return refused(capsys, [*command, "--config", str(path)])
