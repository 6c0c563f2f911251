"""The feel computer over CAN FD against the emulated moteus (profile dms-pitch-moteus),
on the simulated clock: the paper's figures rendered as position-mode scales (with and
without commanded damping), a bumpless mode switch, three axes at 1 kHz within the
budget, and the fault rows (a dead host, lost replies, a fault, a second host, a law
above the ceiling)."""

from __future__ import annotations

import asyncio
import itertools
import math
from typing import Any

import pytest
from drive_bench import (
    B_HW,
    K,
    M,
    fault_is_latched,
    foreign_sender_is_detected,
    legacy_is_papers_half_frequency,
    mode_switch_steps,
    rearm,
    refused_in_one_line,
    state_lost_is_safe_within_three_frames,
    step_run,
)
from moteus_bench import Lockstep, base

from loader_rt.bus import make_frame
from loader_rt.config import from_dict, load_profile
from loader_rt.errors import ConfigError
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis, CommandMode
from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import moteus_config
from loader_rt.plant.pilot import Step
from loader_rt.runtime.budget import check_budget
from loader_rt.runtime.daemon import RunOptions, run
from loader_rt.runtime.links import wire_contract


def _sim(prof: Any, *, duration: float = 3.0) -> dict[str, Any]:
    return step_run(prof, duration_s=duration)[1]


# ------------------------------------------------------------------ acceptance
def test_gradient_mode_with_zero_commanded_damping_keeps_the_continuous_design() -> None:
    """As shipped: the DMS's own 171 N s/m is more than zeta 0.7 needs, so the feel
    commands b = 0 (kd_scale 0: a pure spring in the controller, which a cascaded loop
    cannot render) and the stick's damping alone gives zeta = b / 2 sqrt(K m) = 2.00."""
    summary = _sim(load_profile("dms-pitch-moteus"))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["mode"] == "gradient"
    assert summary["rx_errors"] == {} and summary["missed"] == 0
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.005)
    assert pitch["zeta"] == pytest.approx(B_HW / (2 * math.sqrt(K * M)), abs=0.02)


def test_the_shipped_law_is_a_spring_without_commanded_damping() -> None:
    b = Lockstep(load_profile("dms-pitch-moteus"))
    try:
        b.engage()
        for _ in range(3):
            b.frame()
        sent = b.link.scales_sent(Axis.PITCH)
        assert sent.kd_scale == 0.0
        assert sent.kp_scale == pytest.approx(K * 0.05 ** 2 / (2 * math.pi) / 1.0)
        r = b.ctrl.registers
        assert r[p.Reg.COMMAND_KD_SCALE] == 0.0 and r[p.Reg.COMMAND_VELOCITY] == 0.0
        assert r[p.Reg.COMMAND_TIMEOUT] == pytest.approx(0.1)
        assert r[p.Reg.COMMAND_MAXIMUM_TORQUE] == pytest.approx(500 * 0.05 / (2 * math.pi))
    finally:
        b.close()


def test_gradient_mode_renders_the_feel_zeta_through_kd_scale() -> None:
    """A light stick (10 N s/m of its own): the feel's zeta 0.7 comes from the b it
    commands, rendered as kd_scale at the PWM rate: omega_c and 0.7."""
    d = base()
    d["axes"]["pitch"]["hardware_damping_n_s_per_m"] = 10.0
    summary = _sim(from_dict(d))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    assert pitch["frequency_ratio"] == pytest.approx(1.0, abs=0.005)
    assert pitch["zeta"] == pytest.approx(0.7, abs=0.02)


def test_legacy_mode_is_the_papers_half_frequency() -> None:
    """Legacy force commands in feedforward_torque (both scales 0) at T = 1/32 s: the
    paper's 0.51, and the sampled-data analysis' closed-loop pole of the same loop."""
    summary = _sim(load_profile("dms-pitch-moteus").replace(mode=CommandMode.LEGACY))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["mode"] == "legacy"
    legacy_is_papers_half_frequency(pitch)


@pytest.mark.parametrize("start", [CommandMode.GRADIENT, CommandMode.LEGACY],
                         ids=["gradient-to-legacy", "legacy-to-gradient"])
def test_mode_switch_is_bumpless(start: CommandMode) -> None:
    """The same position mode in both (legacy: both scales 0, the force in
    feedforward_torque), in one frame, no controller-mode switch: under a moving pilot
    the force steps at the switch and in the frames after it (the blend's offset removed)
    stay below legacy's own frame-to-frame steps in the same run (measured: legacy ->
    gradient 1.86 N at the switch against legacy's largest 1.98 N; gradient -> legacy
    1.81 N against 1.99 N)."""
    around, steps = mode_switch_steps(load_profile("dms-pitch-moteus").replace(mode=start),
                                      duration_s=2.7)
    assert around < steps, (around, steps)


def three_axes_at_1khz() -> dict[str, Any]:
    """The three-axis-1khz stick set on three moteus controllers on one FD bus."""
    import tomllib
    from importlib import resources

    d = tomllib.loads(resources.files("loader_rt.profiles").joinpath(
        "three-axis-1khz.toml").read_text())
    d["loader"].update(protocol="moteus", state_period_s=0.001)
    d["bus"].update(fd=True, data_bitrate=5_000_000)
    d["moteus"] = {"resolution": "compact", "axes": {
        ax: {"id": i + 1, "metres_per_turn": 0.05, "kp_nm_per_rev": 4.0,
             "kd_nm_s_per_rev": 2.0, "max_torque_nm": 4.0, "watchdog_timeout_s": 0.05}
        for i, ax in enumerate(("pitch", "roll", "yaw"))}}
    return d


def test_three_axes_at_1khz_fit_one_fd_bus() -> None:
    """Three commands and three 24-byte replies a millisecond at 1 / 5 Mbit/s, by hand
    (loader_rt.fd: 36 + 13 nominal bits, then 1 + 4 + 8 n + 4 + CRC-21 + 7 at a fifth):
    the compact 32-byte commands fit under the default 80 % worst case; float32 commands
    (48 bytes) do not, and the check says which frames take the bus."""
    prof = from_dict(three_axes_at_1khz())
    budget = check_budget(prof, contract=wire_contract(prof))
    by_hand = 3 * ((49 + 293 / 5) + (49 + 229 / 5)) / 1e-3 / 1e6
    assert budget.typical == pytest.approx(by_hand)
    assert budget.worst == pytest.approx(0.725, abs=0.001) and budget.worst < 0.8
    floats = three_axes_at_1khz()
    floats["moteus"]["resolution"] = "float"
    prof = from_dict(floats)
    with pytest.raises(ConfigError, match=r"82.1 % worst case .* exceeds bus.load_limit 80 %; "
                                          r"largest: Moteus1_Position 16.1 %"):
        check_budget(prof, contract=wire_contract(prof))


def test_three_axes_at_1khz_run_on_one_fd_bus() -> None:
    """The compact layout end to end: three controllers engage and run at 1 kHz, every
    reply (int32 registers) read, the summary's bus load the budget's."""
    prof = from_dict(three_axes_at_1khz())
    summary = asyncio.run(run(prof, RunOptions(sim=True, simulated_clock=True, duration_s=0.3,
                                               pilot="step:20"), say=lambda text: None))
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    assert summary["missed"] == 0
    running = {e["axis"] for e in summary["events"] if e["kind"] == "running"}
    assert running == {"pitch", "roll", "yaw"}
    assert summary["bus_load"]["worst_percent"] == pytest.approx(72.5, abs=0.1)


# ------------------------------------------------------------------ fault rows
@pytest.fixture
def bench() -> Any:
    b = Lockstep(load_profile("dms-pitch-moteus"))
    yield b
    b.close()


def test_dead_host_latches_mode_11_within_the_watchdog_and_damps(bench: Lockstep) -> None:
    bench.engage()
    for _ in range(5):
        bench.frame()
    last_feed = bench.ctrl.fed_s
    bench.host_alive = False  # the daemon stops without a goodbye (no stop command)
    bench.ctrl.pilot = Step(40.0, bench.clock.now())  # the pilot pushes: the stick moves
    bench.until(lambda: bench.ctrl.mode == p.Mode.TIMEOUT, 10)
    ctrl = bench.ctrl
    assert ctrl.latched_s is not None
    assert last_feed + 0.1 < ctrl.latched_s <= last_feed + 0.1 + ctrl.period_s + 1e-9
    for _ in range(3):
        bench.frame()
    v = ctrl.vel_rev_per_s()
    assert abs(v) > 0.01  # moving under the pilot ...
    # ... against servo.timeout_mode 12's damping: -kd v (within timeout_max_torque_Nm)
    assert ctrl.torque_nm() == pytest.approx(-0.5 * v)
    assert ctrl.status().mode == 11
    # a position command does not leave the latch; only a stop does
    ctrl.handle(p.parse(p.position_frame(p.PositionCommand(0, 0, 1.0, 0, 0, 4, 0.1))), 9.0)
    assert ctrl.mode == p.Mode.TIMEOUT
    ctrl.handle(p.parse(p.stop_frame()), 9.0)
    assert ctrl.mode == p.Mode.STOPPED and ctrl.torque_nm() == 0.0


def test_a_host_back_finds_the_latch_and_leaves_it_to_the_operator(bench: Lockstep) -> None:
    bench.engage()
    bench.host_alive = False
    bench.until(lambda: bench.ctrl.mode == p.Mode.TIMEOUT, 10)
    bench.host_alive = True
    bench.until(lambda: bench.phase is Phase.LATCHED, 120)
    assert any("watchdog latched (mode 11)" in e.detail for e in bench.loop.events)
    for _ in range(40):  # nothing re-arms by itself: the latch stays
        bench.frame()
    assert bench.ctrl.mode == p.Mode.TIMEOUT
    bench.loop.request_rearm()  # the stop clears it, then the supervision engages again
    bench.until(lambda: bench.loop.confirmed, 100)
    assert bench.ctrl.mode == p.Mode.POSITION


def test_lost_replies_are_safe_within_three_frames() -> None:
    cut = [math.inf]
    b = Lockstep(load_profile("dms-pitch-moteus"), silence=lambda now, axis: now >= cut[0])
    try:
        # measured: 2 frames (a reply is a frame old; 50 ms timeout)
        state_lost_is_safe_within_three_frames(b, cut)
        # the safe law is the controller's: the scales of the safe spring go on
        sent = b.link.scales_sent(Axis.PITCH)
        assert sent.kp_scale == pytest.approx(300 * 0.05 ** 2 / (2 * math.pi), rel=1e-6) or \
            sent.kp_scale < 300 * 0.05 ** 2 / (2 * math.pi)  # (faded in from the feel's)
    finally:
        b.close()


def test_a_fault_is_latched_with_its_code_named(bench: Lockstep) -> None:
    fault_is_latched(bench, 33, "fault (mode 1): 33 motor driver fault", frames=40)
    assert bench.ctrl.mode == p.Mode.FAULT
    rearm(bench)
    assert bench.ctrl.mode == p.Mode.POSITION and bench.ctrl.fault == 0


def test_a_clean_stop_fades_through_the_scales_then_sends_mode_0(bench: Lockstep) -> None:
    bench.engage()
    for _ in range(5):
        bench.frame()
    bench.loop.request_stop()
    kp = [bench.link.scales_sent(Axis.PITCH).kp_scale]
    for _ in range(40):
        bench.frame()
        if bench.loop.stopped:
            break
        kp.append(bench.link.scales_sent(Axis.PITCH).kp_scale)
    bench.loop.flush()
    bench.frame()  # the controller reads the stop
    assert bench.loop.stopped and bench.ctrl.mode == p.Mode.STOPPED
    assert kp[-1] < 0.2 * kp[0] and all(b <= a + 1e-12 for a, b in itertools.pairwise(kp[1:]))


def test_second_sender_on_our_command_id_is_detected(bench: Lockstep) -> None:
    data = p.position_frame(p.PositionCommand(2.0, 0.0, 0.0, 1.0, 1.0, 4.0, 0.1))
    foreign_sender_is_detected(bench, make_frame(p.arbitration_id(0, 1), data,
                                                 timestamp=bench.clock.now(), fd=True,
                                                 extended=True))
    assert bench.link.rx_errors["foreign"] == 1


@pytest.mark.parametrize("command", [["plant", "--protocol", "moteus", "-i", "virtual", "-c",
                                      "moteus-refused"], ["run", "--sim"]],
                         ids=["plant", "run"])
def test_k_above_the_kp_ceiling_is_refused_at_start_up(
        tmp_path: Any, capsys: pytest.CaptureFixture[str], command: list[str]) -> None:
    err = refused_in_one_line(tmp_path, capsys, command, "dms-pitch-moteus",
                              "kp_nm_per_rev = 1.0", "kp_nm_per_rev = 0.5")
    assert "above the configured kp 0.5" in err, err
    with pytest.raises(ConfigError):
        moteus_config(from_dict({**base(), "moteus": {"axes": {"pitch": {
            **base()["moteus"]["axes"]["pitch"], "kp_nm_per_rev": 0.5}}}}))


def test_hostile_frames_change_nothing_they_should_not(bench: Lockstep) -> None:
    """A command whose registers are NaN or infinite takes their defaults (the position
    holds; the torque stays finite); a reply with a NaN position, a truncated one or a
    classic frame on the reply id is counted and gives no state."""
    ctrl = bench.ctrl
    ctrl.handle(p.parse(p.position_frame(p.PositionCommand(
        math.nan, 0.0, math.inf, math.nan, -math.inf, math.nan, math.nan))), 0.0)
    assert ctrl.mode == p.Mode.POSITION and ctrl.timeout_s == math.inf
    assert math.isfinite(ctrl.torque_nm())
    assert ctrl.registers[p.Reg.COMMAND_KP_SCALE] == 1.0  # the default
    ctrl.handle(p.parse(p.stop_frame()), 0.0)
    bench.engage()
    reply_id = p.arbitration_id(1, 0, reply=False)
    nan_reply = p.reply_frame([(p.Reg.MODE, p.Res.INT8, 10), (p.Reg.POSITION, p.Res.INT16,
                                                             math.nan),
                               (p.Reg.VELOCITY, p.Res.INT16, 0.0), (p.Reg.TORQUE, p.Res.INT16, 0.0),
                               (p.Reg.VOLTAGE, p.Res.INT8, 24), (p.Reg.TEMPERATURE, p.Res.INT8, 30),
                               (p.Reg.FAULT, p.Res.INT8, 0)])
    for data, fd in ((nan_reply, True), (nan_reply[:7], True), (bytes(8), False)):
        bench.buses[2].send(make_frame(reply_id, data, fd=fd, extended=True,
                                       timestamp=bench.clock.now()))
    bench.frame()
    errors = bench.link.rx_errors
    assert errors["malformed"] == 2 and errors["not_fd"] == 1
