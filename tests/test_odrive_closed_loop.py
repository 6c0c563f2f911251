"""The feel computer over CAN against the emulated ODrive (profile dms-pitch-odrive),
on the simulated clock: the paper's figures rendered in the drive's own loop, and the
fault rows (a dead host, lost heartbeats or estimates, a drive error, a second host)."""

from __future__ import annotations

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
from odrive_bench import Lockstep
from odrive_dbc import base

from loader_rt.bus import make_frame
from loader_rt.config import from_dict, load_profile
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis, CommandMode
from loader_rt.odrive import protocol as p
from loader_rt.plant.odrive_drive import DriveWatchdog


def _sim(prof: Any, *, duration: float = 3.0) -> dict[str, Any]:
    return step_run(prof, duration_s=duration)[1]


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
    d = base()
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
    legacy_is_papers_half_frequency(pitch)
    assert pitch["overshoot"] == pytest.approx(1.07, abs=0.02)  # Table I, b = 171.04


# ------------------------------------------------------------------ fault rows
@pytest.fixture
def bench() -> Any:
    b = Lockstep(load_profile("dms-pitch-odrive"))
    yield b
    b.close()


def test_dead_host_the_drive_disarms_within_its_watchdog(bench: Lockstep) -> None:
    bench.engage()
    for _ in range(10):
        bench.frame()
    bench.host_alive = False  # the daemon stops without a goodbye (no DISENGAGE)
    t_dead = bench.clock.now()
    bench.until(lambda: not bench.axis.armed, 10)
    axis = bench.axis
    # the last setpoint the drive took (the one flushed at t_dead may arrive a sample
    # later, its stamp is the sender's)
    last_feed = axis.fed_s
    assert t_dead - bench.period_s <= last_feed <= t_dead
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
        # measured: 3 frames (heartbeat every 10 ms, 50 ms state timeout), 2 (estimates)
        state_lost_is_safe_within_three_frames(b, cut)
    finally:
        b.close()


def test_drive_error_is_latched_named_and_rearmed_by_the_operator_only(bench: Lockstep) -> None:
    fault_is_latched(bench, 0x20, "DRV_FAULT", frames=100)  # three seconds
    assert not bench.axis.armed and bench.axis.errors == 0x20
    rearm(bench)
    assert bench.axis.armed and bench.axis.errors == 0


def test_second_host_on_our_setpoint_id_is_detected(bench: Lockstep) -> None:
    arb_id, payload = p.encode(p.Firmware.V0_6, 0, p.SetInputPos(2.0, 0.0, 0.0))
    foreign_sender_is_detected(bench, make_frame(arb_id, payload, timestamp=bench.clock.now()))


def test_firmware_0_5_drive_engages_with_its_own_heartbeat() -> None:
    """The 0.5 layout end to end: no Get_Version answer (0.2 s), its Heartbeat, no
    Get_Torques (the force is the law computed from the estimates): the same figures."""
    d = base()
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
    err = refused_in_one_line(tmp_path, capsys, command, "dms-pitch-odrive", line, bad)
    assert needle in err, err


@pytest.mark.parametrize("start", [CommandMode.GRADIENT, CommandMode.LEGACY],
                         ids=["gradient-to-legacy", "legacy-to-gradient"])
def test_mode_switch_in_the_drive_is_bumpless(start: CommandMode) -> None:
    """The same position mode in both (legacy: pos_gain 0, the force in torque_ff), the
    gains in the safe order: under a moving pilot the switch steps the drive's force less
    than legacy's own frame steps do (the DBC loader's criterion,
    tests/test_daemon_safety.py, allows 3 x)."""
    around, steps = mode_switch_steps(load_profile("dms-pitch-odrive").replace(mode=start),
                                      duration_s=2.5)
    assert around < steps, (around, steps)  # measured 1.76 vs 1.98 N, 1.70 vs 2.05 N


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
    d = base()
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
