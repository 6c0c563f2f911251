"""The feel computer over CANopen against the emulated CiA 402 drive (profile
dms-pitch-cia402), on the simulated clock: the paper's figures with the feel computer
closing the loop through torque set-points latched on the frame's SYNC, and the fault
rows (the host's heartbeat stops, the drive's heartbeat or a TPDO lost, a drive fault,
a second host)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from cia402_bench import Lockstep
from drive_bench import (
    K,
    fault_is_latched,
    foreign_sender_is_detected,
    legacy_is_papers_half_frequency,
    rearm,
    refused_in_one_line,
    state_lost_is_safe_within_three_frames,
    step_run,
)

from loader_rt.analysis.compensated import step_response
from loader_rt.bus import make_frame
from loader_rt.cia402.objects import State
from loader_rt.config import Profile, load_profile
from loader_rt.feel.supervision import Phase
from loader_rt.messages import Axis
from loader_rt.plant.cia402_node import HEARTBEAT_LOST
from loader_rt.runtime.daemon import Daemon

X_STATIC_M = 20.0 / K


def _sim(prof: Profile, duration: float = 3.0) -> tuple[Daemon, dict[str, Any]]:
    return step_run(prof, duration_s=duration)


def _step(daemon: Daemon) -> np.ndarray:
    rt = daemon.loop.axes[Axis.PITCH]  # type: ignore[union-attr]
    t, x = np.array(rt.trace.time_s), np.array(rt.trace.position_m)
    return x[t >= daemon.step_time_s - 1e-9][:40]  # type: ignore[operator]


# ------------------------------------------------------------------ acceptance
def test_legacy_is_the_papers_half_frequency() -> None:
    """Legacy force commands as target torques latched on the frame's SYNC at T = 1/32 s
    with the DMS's own 171 N s/m: the paper's 0.51, and the sampled-data analysis'
    closed-loop pole of the same loop (one-frame delay, zero-order hold)."""
    _, summary = _sim(load_profile("dms-pitch-cia402"))
    pitch = summary["axes"]["pitch"]
    assert summary["outcome"] == "completed" and summary["mode"] == "legacy"
    assert summary["rx_errors"] == {} and summary["missed"] == 0
    legacy_is_papers_half_frequency(pitch)
    assert pitch["overshoot"] == pytest.approx(1.07, abs=0.02)  # Table I, b = 171.04


def test_compensated_is_the_project_loaders_response() -> None:
    """Compensated force mode: frame by frame the same step response as on the project's
    own loader (dms-pitch over its DBC) and as the design's recursion, within 1 % of the
    static deflection; the same figures within 1 %: overshoot, and the pair of the law
    on the plant each response shows (omega_n within 1 %, zeta within 0.01), both
    within 1 % of the design's own pair."""
    own, own_summary = _sim(load_profile("dms-pitch").replace(compensated=True))
    ours, summary = _sim(load_profile("dms-pitch-cia402").replace(compensated=True))
    assert summary["mode"] == "compensated" and summary["rx_errors"] == {}
    y, y_own = _step(ours), _step(own)
    ref = step_response(ours.designs[Axis.PITCH], y.size) * X_STATIC_M
    assert np.max(np.abs(y - y_own)) <= 0.01 * X_STATIC_M
    assert np.max(np.abs(y - ref)) <= 0.01 * X_STATIC_M
    pitch, mine = summary["axes"]["pitch"], own_summary["axes"]["pitch"]
    assert pitch["overshoot"] == pytest.approx(mine["overshoot"], rel=0.01)
    assert pitch["final_position_normalised"] == pytest.approx(1.0, abs=0.01)
    assert pitch["pair_fit"] == mine["pair_fit"] == "plant"
    assert pitch["omega_n"] == pytest.approx(mine["omega_n"], rel=0.01)
    assert pitch["zeta"] == pytest.approx(mine["zeta"], abs=0.01)
    assert pitch["frequency_ratio"] == pytest.approx(mine["frequency_ratio"], rel=0.01)
    for got in (pitch, mine):
        assert got["omega_n"] == pytest.approx(got["design_omega_n"], rel=0.01)
        assert got["zeta"] == pytest.approx(got["design_zeta"], abs=0.01)


# ------------------------------------------------------------------ fault rows
@pytest.fixture
def bench() -> Any:
    b = Lockstep()
    yield b
    b.close()


def test_host_heartbeat_stops_the_drive_quick_stops_within_its_consumer_time(
        bench: Lockstep) -> None:
    """The daemon dies without a goodbye: no SYNC, no RPDO, no heartbeat. The drive's
    heartbeat consumer (0x1016: 100 ms on node 127) trips in the first sample after the
    consumer time since the host's last heartbeat: EMCY 0x8130 and the abort connection
    option code 0x6007 = 3, quick stop (torque off)."""
    bench.engage()
    for _ in range(5):
        bench.frame()
    last_heartbeat = bench.clock.now()  # this frame's heartbeat was the last
    bench.host_alive = False
    bench.until(lambda: bench.axis.state is State.QUICK_STOP_ACTIVE, 10)
    stopped = bench.axis.quick_stopped_s
    assert stopped is not None
    assert 0.1 < stopped - last_heartbeat <= 0.1 + bench.dt + 1e-9
    assert bench.axis.torque_permille() == 0
    assert bench.drive.emcy_sent == [(Axis.PITCH, HEARTBEAT_LOST)]


@pytest.mark.parametrize("lost", [0x701, 0x181, 0x281], ids=["heartbeat", "tpdo1", "tpdo2"])
def test_lost_drive_heartbeat_or_tpdo_is_safe_within_three_frames(lost: int) -> None:
    cut = [math.inf]
    b = Lockstep(silence=lambda now, axis, cob: cob == lost and now >= cut[0])
    try:
        state_lost_is_safe_within_three_frames(b, cut)
    finally:
        b.close()


def test_drive_fault_is_latched_with_its_emcy_code_and_reset_by_rearm_only(
        bench: Lockstep) -> None:
    # continuous over-current; three seconds: no fault reset without the re-arm policy
    fault_is_latched(bench, 0x2310, "EMCY 0x2310 (continuous over-current)", frames=100)
    assert bench.axis.state is State.FAULT and bench.axis.error_code == 0x2310
    rearm(bench)  # the fault reset edge, then the walk
    assert bench.axis.enabled and bench.axis.error_code == 0


def test_second_host_on_our_rpdo_is_detected(bench: Lockstep) -> None:
    foreign_sender_is_detected(bench, make_frame(0x201, bytes([0x0F, 0, 0x10, 0x27]),
                                                 timestamp=bench.clock.now()))


def test_start_up_walks_the_state_machine_one_transition_a_sync(bench: Lockstep) -> None:
    """SWITCH ON DISABLED at power-up -> READY TO SWITCH ON (the link's idle SHUTDOWN: no
    torque) -> SWITCHED ON -> OPERATION ENABLED, one per SYNC after the supervision's
    ENGAGE; the drive's heartbeat says OPERATIONAL."""
    seen: list[State] = [bench.axis.state]
    for _ in range(40):
        bench.frame()
        if not seen or seen[-1] is not bench.axis.state:
            seen.append(bench.axis.state)
        if bench.loop.confirmed:
            break
    assert seen == [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON,
                    State.OPERATION_ENABLED]
    assert bench.drive.local_node(Axis.PITCH).nmt.state == "OPERATIONAL"
    assert any("configured: CST" in e.detail for e in bench.loop.events)


def test_a_drive_that_will_not_switch_on_is_noted_with_its_statusword() -> None:
    """A drive stuck in SWITCH ON DISABLED (its enable input open, say): the walk's
    refusal names the command and the statusword; the supervision never confirms."""
    b = Lockstep()
    try:
        axis = b.axis
        real = axis.command

        def stuck(controlword: int, t_s: float) -> None:
            if controlword & 0x0F != 0x06:  # every command but SHUTDOWN is obeyed
                real(controlword, t_s)
            axis.controlword = controlword

        axis.command = stuck
        for _ in range(20):
            b.frame()
        assert not b.loop.confirmed
        notes = [e.detail for e in b.loop.events if "refused" in e.detail]
        assert notes and "refused SHUTDOWN (controlword 0x0006)" in notes[0]
        assert "statusword 0x0240 (SWITCH ON DISABLED)" in notes[0]
    finally:
        b.close()


@pytest.mark.parametrize("command", [["plant", "--protocol", "cia402", "-i", "virtual", "-c",
                                      "c402-refused"], ["run", "--sim"]], ids=["plant", "run"])
def test_cli_refuses_gradient_mode_in_one_line(tmp_path: Any, capsys: pytest.CaptureFixture[str],
                                               command: list[str]) -> None:
    err = refused_in_one_line(tmp_path, capsys, command, "dms-pitch-cia402",
                              'mode = "legacy"', 'mode = "gradient"')
    assert "mode 'gradient' is not supported" in err, err


def test_a_simulated_run_gives_the_same_bits_twice() -> None:
    """The SDO start-up answered in the same thread (the drive's ``serve``), the SYNC at
    the frame instant: two runs in one process are the same, bit for bit."""
    def bits() -> tuple[bytes, ...]:
        daemon, _ = _sim(load_profile("dms-pitch-cia402"), duration=1.5)
        assert daemon.world is not None and daemon.loop is not None
        tr, rt = daemon.world.traces[Axis.PITCH], daemon.loop.axes[Axis.PITCH]
        return (np.asarray(tr.position_m).tobytes(), np.asarray(tr.force_n).tobytes(),
                np.asarray(rt.trace.command_n, dtype=float).tobytes(),
                f"{daemon.world.loader.samples} {daemon.world.loader.tx_frames}".encode())
    assert bits() == bits()


def test_the_wire_bytes_as_the_objects_define_them(bench: Lockstep) -> None:
    """Golden decode from CiA 402 and CiA 301 alone (struct, little endian): RPDO1 is
    controlword u16 + target torque i16, TPDO1 statusword u16 + position i32, TPDO2
    velocity i32 + torque actual i16, the SYNC has no data, the host's heartbeat is
    OPERATIONAL (5). What the bytes say is what the drive holds."""
    import struct

    bench.engage()
    for _ in range(3):
        bench.frame()
    seen: dict[int, bytes] = {}
    while (frame := bench.buses[2].recv(timeout=0)) is not None:
        seen[frame.arbitration_id] = bytes(frame.data)
    assert seen[0x080] == b"" and seen[0x77F] == bytes([5])
    cw, target = struct.unpack("<Hh", seen[0x201])
    assert cw == 0x000F and target == bench.axis.target_permille
    sw, pos = struct.unpack("<Hi", seen[0x181])
    vel, torque = struct.unpack("<ih", seen[0x281])
    actual = bench.axis.actuals()
    assert (sw, pos, vel, torque) == (0x0237, actual.position_inc, actual.velocity_units,
                                      actual.torque_permille)
    assert seen[0x701] == bytes([5])  # the drive's heartbeat: OPERATIONAL


def test_two_drives_on_one_bus_each_their_own_node() -> None:
    """Pitch on node 1, roll on node 2, one SYNC for both: the same paper figure on each."""
    from cia402_bench import base

    from loader_rt.config import from_dict

    data = base()
    data["name"] = "two-axis-cia402"
    data["axes"]["roll"] = dict(data["axes"]["pitch"])
    data["cia402"]["axes"]["roll"] = {**data["cia402"]["axes"]["pitch"], "node_id": 2}
    daemon, summary = _sim(from_dict(data))
    assert summary["outcome"] == "completed" and summary["rx_errors"] == {}
    for axis in ("pitch", "roll"):
        assert summary["axes"][axis]["frequency_ratio"] == pytest.approx(0.51, abs=0.03)
    assert daemon.world is not None
    assert daemon.world.loader.rx_ids >= {0x181, 0x182, 0x281, 0x282, 0x701, 0x702}


def test_a_drive_found_faulted_at_start_up_waits_for_the_operator(bench: Lockstep) -> None:
    """A new daemon finds the drive in FAULT (configured over SDO all the same): no fault
    reset, no torque, latched, until SIGUSR1's re-arm."""
    bench.drive.fail(Axis.PITCH, 0x4310)  # over-temperature, before the first frame
    words: list[int] = []
    axis, real = bench.axis, bench.axis.command
    axis.command = lambda cw, t: (words.append(cw), real(cw, t))[1]
    for _ in range(60):
        bench.frame()
    assert bench.phase is Phase.LATCHED and not bench.loop.confirmed
    assert bench.axis.state is State.FAULT and bench.axis.torque_permille() == 0
    assert len(words) >= 55 and not any(cw & 0x80 for cw in words)  # no fault reset
    bench.loop.request_rearm()
    bench.until(lambda: bench.loop.confirmed, 100)
    assert bench.axis.enabled
