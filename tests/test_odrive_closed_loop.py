"""The feel computer over CAN against the emulated ODrive (profile dms-pitch-odrive),
on the simulated clock: the paper's figures rendered in the drive's own loop, and the
fault rows (a dead host, lost heartbeats or estimates, a drive error, a second host)."""

from __future__ import annotations

import asyncio
import itertools
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

import pytest

from loader_rt.analysis import Loop, sampled_stick_mode
from loader_rt.bus import make_frame, open_bus, shutdown_bus
from loader_rt.config import BusConfig, from_dict, load_profile
from loader_rt.feel.supervision import EventKind, Phase
from loader_rt.messages import Axis, CommandMode
from loader_rt.odrive import protocol as p
from loader_rt.plant.odrive_drive import DriveWatchdog
from loader_rt.plant.odrive_node import EmulatedOdrive, SilenceHook
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.daemon import RunOptions, run
from loader_rt.runtime.links import open_link
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.odrive_link import OdriveLink
from loader_rt.runtime.scheduler import FrameTick

M, K, B_HW = 1.042, 1751.26, 171.04
_ids = itertools.count()


def data() -> dict[str, Any]:
    text = resources.files("loader_rt.profiles").joinpath("dms-pitch-odrive.toml").read_text()
    return tomllib.loads(text)


def _sim(prof: Any, *, duration: float = 3.0) -> dict[str, Any]:
    options = RunOptions(sim=True, simulated_clock=True, duration_s=duration, pilot="step:20")
    return asyncio.run(run(prof, options, say=lambda text: None))


# ------------------------------------------------------------------ acceptance
def test_gradient_mode_as_shipped_keeps_the_continuous_design() -> None:
    """dms-pitch-odrive as shipped: the DMS's 171 N s/m (the drive's vel_gain) is more
    than the feel's zeta 0.7 needs, so the feel commands b = 0 and the continuous design
    is K = 1751 N/m, b = 171 N s/m: omega_c, zeta = b / 2 sqrt(K m) = 2.00."""
    summary = _sim(load_profile("dms-pitch-odrive"))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["mode"] == "gradient"
    assert summary["rx_errors"] == {} and summary["missed"] == 0
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.01)
    assert pitch["zeta"] == pytest.approx(B_HW / (2 * math.sqrt(K * M)), abs=0.03)


def test_gradient_mode_renders_the_feel_zeta_in_the_drive() -> None:
    """A light stick (10 N s/m of its own): the feel's zeta 0.7 comes from the b it
    commands, rendered by the drive's vel_gain at 8 kHz: omega_c and 0.7, where legacy
    mode loses half the frequency (brief section 6)."""
    d = data()
    d["axes"]["pitch"]["hardware_damping_n_s_per_m"] = 10.0
    d["odrive"]["axes"]["pitch"]["vel_limit_max_turns_per_s"] = 400.0  # (K/b) span is larger
    summary = _sim(from_dict(d))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.01)
    assert pitch["zeta"] == pytest.approx(0.7, abs=0.03)


def test_legacy_mode_is_the_papers_half_frequency() -> None:
    """Legacy force commands in torque_ff at T = 1/32 s with the DMS's 171 N s/m in the
    drive's vel_gain (an 8 kHz damper, as the DMS's analog one): the paper's 0.51, and the
    sampled-data analysis' closed-loop pole of the same loop."""
    summary = _sim(load_profile("dms-pitch-odrive").replace(mode=CommandMode.LEGACY))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["mode"] == "legacy"
    assert pitch["frequency_ratio"] == pytest.approx(0.51, abs=0.03)
    mode = sampled_stick_mode(Loop(M, B_HW, K, 1 / 32))
    assert pitch["omega_n"] == pytest.approx(float(mode.omega_n_rad_per_s), rel=0.01)
    assert pitch["zeta"] == pytest.approx(float(mode.zeta), abs=0.02)
    assert pitch["overshoot"] == pytest.approx(1.07, abs=0.02)  # Table I, b = 171.04


# ------------------------------------------------------------------ fault rows
class Lockstep:
    """FeelLoop with the ODrive link (as the daemon builds it) and the emulated drive on
    one in-process bus, a simulated clock, frames at T and drive samples every 1 ms."""

    def __init__(self, prof: Any, *, silence: SilenceHook | None = None,
                 watchdog: DriveWatchdog | None = None) -> None:
        cfg = BusConfig(interface="loader-rt-inproc", channel=f"odemu-loop-{next(_ids)}",
                        kwargs=(("preserve_timestamps", True),))
        self.buses = [open_bus(cfg) for _ in range(3)]
        self.clock = SimulatedClock()
        link = open_link(prof, self.buses[0], now=self.clock.now, wall_clock=self.clock.now)
        assert isinstance(link, OdriveLink)
        self.link = link
        self.loop = FeelLoop(prof, self.buses[0], clock=self.clock, link=link)
        self.drive = EmulatedOdrive(prof, self.buses[1], stamped=True, silence=silence,
                                    time_origin_s=0.0,
                                    watchdog=None if watchdog is None else {Axis.PITCH: watchdog})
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
        assert self.axis.armed


@pytest.fixture
def bench() -> Any:
    b = Lockstep(load_profile("dms-pitch-odrive"))
    yield b
    b.close()


def test_dead_host_the_drive_disarms_within_its_watchdog(bench: Lockstep) -> None:
    bench.engage()
    for _ in range(10):
        bench.frame()
    last_feed = bench.axis.fed_s
    bench.host_alive = False  # the daemon stops without a goodbye (no DISENGAGE)
    t_dead = bench.clock.now()
    bench.until(lambda: not bench.axis.armed, 10)
    axis = bench.axis
    assert axis.errors == p.WATCHDOG_EXPIRED[p.Firmware.V0_6]
    # disarmed in the first control period after the timeout since the last setpoint
    assert bench.drive.last_sample_s is not None
    timeout = load_profile("dms-pitch-odrive").loader.watchdog_timeout_s
    assert axis.disarmed_s is not None
    assert last_feed + timeout < axis.disarmed_s <= last_feed + timeout + axis.period_s + 1e-9
    # within its timeout of the host's death, to the control period that checks it
    assert axis.disarmed_s - t_dead <= timeout + axis.period_s + 1e-9
    assert axis.heartbeat().axis_state == p.AxisState.IDLE


@pytest.mark.parametrize("lost", [p.Cmd.HEARTBEAT, p.Cmd.GET_ENCODER_ESTIMATES],
                         ids=["heartbeat", "estimates"])
def test_lost_heartbeat_or_estimates_is_safe_within_three_frames(lost: p.Cmd) -> None:
    cut = [math.inf]
    b = Lockstep(load_profile("dms-pitch-odrive"),
                 silence=lambda now, axis, cmd: cmd == lost and now >= cut[0])
    try:
        b.engage()
        for _ in range(5):
            b.frame()
        cut[0] = b.clock.now() + 1e-6  # from the next drive sample on
        n = len(b.loop.events)
        frames = b.until(lambda: b.phase is Phase.SAFE, 10)
        # measured: 3 frames (heartbeat every 10 ms, 50 ms state timeout), 2 (estimates)
        assert frames <= 3
        assert [e.kind for e in list(b.loop.events)[n:]] == [EventKind.STATE_LOST]
    finally:
        b.close()


def test_drive_error_is_latched_named_and_rearmed_by_the_operator_only(bench: Lockstep) -> None:
    bench.engage()
    bench.drive.fail(Axis.PITCH, 0x20)  # DRV_FAULT
    assert bench.until(lambda: bench.phase is Phase.SAFE, 10) <= 3  # the safe law at once
    # the shipped policy (3 attempts, rearm_latched = false): a drive's own error is not
    # re-armed by an attempt: LATCHED once the recovery hold has passed, said so
    assert bench.loop.supervision.rearm_attempts == 3
    hold_frames = math.ceil(bench.loop.supervision.recover_hold_s / bench.period_s)
    bench.until(lambda: bench.phase is Phase.LATCHED, hold_frames + 3)
    assert any("DRV_FAULT" in e.detail for e in bench.loop.events)
    assert EventKind.REARM_HELD in [e.kind for e in bench.loop.events]
    for _ in range(100):  # three seconds: nothing re-arms by itself
        bench.frame()
    assert bench.phase is Phase.LATCHED and not bench.axis.armed and bench.axis.errors == 0x20
    bench.loop.request_rearm()  # SIGUSR1's path
    bench.until(lambda: bench.loop.confirmed, 100)
    assert bench.axis.armed and bench.axis.errors == 0


def test_second_host_on_our_setpoint_id_is_detected(bench: Lockstep) -> None:
    bench.engage()
    arb_id, payload = p.encode(p.Firmware.V0_6, 0, p.SetInputPos(2.0, 0.0, 0.0))
    bench.buses[2].send(make_frame(arb_id, payload, timestamp=bench.clock.now()))
    bench.frame()
    bench.frame()
    assert bench.link.axes[Axis.PITCH].foreign_count == 1
    assert bench.phase is Phase.SAFE
    assert EventKind.FOREIGN_SENDER in [e.kind for e in bench.loop.events]


def test_firmware_0_5_drive_engages_with_its_own_heartbeat() -> None:
    """The 0.5 layout end to end: no Get_Version answer (0.2 s), its Heartbeat, no
    Get_Torques (the force is the law computed from the estimates): the same figures."""
    d = data()
    d["odrive"]["axes"]["pitch"].update(firmware="0.5", torque_msg_rate_ms=0)
    summary = _sim(from_dict(d))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.01)
    assert pitch["zeta"] == pytest.approx(B_HW / (2 * math.sqrt(K * M)), abs=0.03)


@pytest.mark.parametrize("command", [["plant", "--protocol", "odrive", "-i", "virtual", "-c",
                                      "odemu-refused"], ["run", "--sim"]], ids=["plant", "run"])
@pytest.mark.parametrize(("line", "bad", "needle"), [
    ("drive_damping = true", "drive_damping = false", "below b_min_n_s_per_m"),
    ("metres_per_turn = 0.05", "metres_per_turn = 0.2", "beyond the drive's torque range"),
], ids=["b_min", "torque"])
def test_cli_refuses_what_the_drive_cannot_render_in_one_line(
        tmp_path: Any, capsys: pytest.CaptureFixture[str], command: list[str],
        line: str, bad: str, needle: str) -> None:
    """The link's refusals (tests/test_odrive_link.py) reach both commands before a bus
    opens: one line, exit 2."""
    from loader_rt.cli import main

    text = resources.files("loader_rt.profiles").joinpath("dms-pitch-odrive.toml").read_text()
    assert line in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(line, bad))
    assert main([*command, "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


@pytest.mark.parametrize("start", [CommandMode.GRADIENT, CommandMode.LEGACY],
                         ids=["gradient-to-legacy", "legacy-to-gradient"])
def test_mode_switch_in_the_drive_is_bumpless(start: CommandMode) -> None:
    """The same position mode in both (legacy: pos_gain 0, the force in torque_ff), the
    gains in the safe order: under a moving pilot the switch steps the drive's force no
    more than legacy's own frame steps do (the DBC loader's criterion,
    tests/test_daemon_safety.py)."""
    from loader_rt.runtime.daemon import Daemon

    prof = load_profile("dms-pitch-odrive").replace(mode=start)
    options = RunOptions(sim=True, simulated_clock=True, duration_s=2.5, pilot="sine:10@1.0",
                         switch_mode_at_s=1.6)
    daemon = Daemon(prof, options, say=lambda text: None)
    summary = asyncio.run(daemon.run())
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    assert any("bumpless" in e["event"] for e in summary["events"])
    assert daemon.world is not None
    tr = daemon.world.traces[Axis.PITCH]
    jumps = [(t, abs(b - a)) for t, (a, b) in
             zip(tr.time_s[1:], itertools.pairwise(tr.force_n), strict=False)]
    around = [j for t, j in jumps if 1.55 <= t <= 1.75]
    # the reference: the legacy stretch's own frame steps (a held force command steps
    # every frame under a moving pilot), before the switch or after it
    legacy = (1.1, 1.5) if start is CommandMode.LEGACY else (1.9, 2.3)
    steps = [j for t, j in jumps if legacy[0] <= t <= legacy[1]]
    assert max(around) < 3 * max(steps) + 0.05, (max(around), max(steps))


@pytest.mark.parametrize(("watchdog", "refusal"), [
    (DriveWatchdog(True, 0.08), None),
    (DriveWatchdog(False, 0.08), "the drive's watchdog is off"),
    (DriveWatchdog(True, 0.5), "watchdog_timeout 0.5 s is not within"),
], ids=["on", "off", "too-long"])
def test_link_reads_the_drives_watchdog_over_sdo(watchdog: DriveWatchdog,
                                                  refusal: str | None) -> None:
    """With watchdog_sdo_ids the link reads the emulated drive's own watchdog (set over
    USB on a real one) and refuses a drive whose watchdog is off or too long: it never
    engages (the loop latched, the drive IDLE)."""
    d = data()
    d["odrive"]["axes"]["pitch"]["watchdog_sdo_ids"] = [10, 11]
    b = Lockstep(from_dict(d), watchdog=watchdog)
    try:
        if refusal is None:
            b.engage()
            assert any("watchdog on, 0.08 s (read back over SDO)" in e.detail
                       for e in b.loop.events)
            return
        for _ in range(60):
            b.frame()
        assert b.link.drive_stage(Axis.PITCH) == "refused"
        assert any(refusal in e.detail for e in b.loop.events), [e.detail for e in b.loop.events]
        assert not b.loop.confirmed and not b.axis.armed
        assert b.phase is Phase.LATCHED
    finally:
        b.close()
