"""The ODrive link against the other end: a drive scripted from ODrive's own DBC
(cantools builds every reply, decodes every frame the link sends) on a real python-can
virtual bus, and the third-party ``odrive_can.mock.ODriveCANMock``; the profile's
[odrive] refusals; the bus budget of the ODrive message set."""

from __future__ import annotations

import asyncio
import copy
import itertools
import math
from typing import Any

import can
import pytest
from odrive_dbc import DBC, base, profile  # the tests' folder: ODrive's DBCs, profile

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.config import BusConfig, from_dict
from loader_rt.errors import ConfigError
from loader_rt.feel.supervision import Law
from loader_rt.messages import Axis, CommandMode, ControlRequest
from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import odrive_config
from loader_rt.odrive.law import Gains, law_of
from loader_rt.runtime.budget import check_budget
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.link import AxisCommand, HostStatus
from loader_rt.runtime.links import open_link, wire_contract
from loader_rt.runtime.odrive_link import ANSWER_TIMEOUT_S, ANSWER_TRIES, OdriveLink
from loader_rt.runtime.timing import FrameStats

_ids = itertools.count()


# ------------------------------------------------------------------ config refusals
@pytest.mark.parametrize(("change", "message"), [
    ({"node_id": 64}, "node_id must be an integer 0..63"),
    ({"firmware": "0.4"}, "unknown ODrive firmware"),
    ({"direction": 0}, "direction must be 1 or -1"),
    ({"metres_per_turn": 0.2}, "beyond the drive's torque range"),
    ({"current_limit_a": 10.0}, "beyond the drive's torque range"),
    ({"enable_watchdog": False}, "enable_watchdog must be true"),
    ({"watchdog_timeout_s": 0.5}, "longer than the profile's bound"),
    ({"watchdog_timeout_s": 0.04}, "at least two frames"),
    ({"encoder_msg_rate_ms": 2}, "the loop expects one every 1 ms"),
    ({"torque_msg_rate_ms": 5}, r"must be 0 \(no read-back\) or encoder_msg_rate_ms"),
    ({"heartbeat_msg_rate_ms": 100}, "at most half of state_timeout_s"),
    ({"firmware": "0.5"}, "firmware 0.5 has no Get_Torques"),
    ({"vel_limit_max_turns_per_s": 50.0}, "vel_limit must be at least 102 turn/s"),
    ({"drive_damping": False}, "the feel law's damping 0 N s/m is below b_min_n_s_per_m 1 "),
    ({"bogus": 1}, "unknown key 'bogus'"),
], ids=lambda v: str(v)[:40])
def test_bad_odrive_values_are_one_line_refusals(change: dict[str, Any], message: str) -> None:
    prof = profile(**change)
    with pytest.raises(ConfigError, match=message) as err:
        odrive_config(prof)
    assert "\n" not in str(err.value)


def test_protocol_key_and_missing_section() -> None:
    data = base()
    data["loader"]["protocol"] = "canopen"
    with pytest.raises(ConfigError, match=r"loader\.protocol must be one of dbc, odrive"):
        from_dict(data)
    data = base()
    del data["odrive"]["axes"]
    with pytest.raises(ConfigError, match=r"\[odrive.axes"):
        wire_contract(from_dict(data))  # the start-up budget's contract: before anything opens


def _cockpit(period_s: float) -> Any:
    """Three ODrive axes at 1/period_s with encoder and torque read-back every frame."""
    data = base()
    rate = round(period_s * 1e3)
    data.update(period_s=period_s, gradient_min_period_s=0.02, gradient_refresh_s=0.02)
    data["loader"].update(sample_period_s=period_s, watchdog_timeout_s=0.1)
    for i, ax in enumerate(("pitch", "roll", "yaw")):
        data["axes"][ax] = dict(data["axes"]["pitch"])
        data["odrive"]["axes"][ax] = {**data["odrive"]["axes"]["pitch"], "node_id": i,
                                      "encoder_msg_rate_ms": rate, "torque_msg_rate_ms": rate,
                                      "watchdog_timeout_s": 0.05}
    return from_dict(data)


def test_budget_refuses_three_axes_at_1khz_and_accepts_500hz() -> None:
    with pytest.raises(ConfigError, match=r"exceeds bus.load_limit 80 %; largest: Axis\d_") as err:
        check_budget(p1 := _cockpit(0.001), contract=wire_contract(p1))
    assert "Get_Encoder_Estimates" in str(err.value) or "Get_Torques" in str(err.value)
    budget = check_budget(p2 := _cockpit(0.002), contract=wire_contract(p2))
    assert 0.5 < budget.worst < 0.8
    # by hand: per axis Set_Input_Pos, estimates and torques at 500 Hz, heartbeat at
    # 100 Hz, the two gains at 50 Hz; 8-byte frames, 135 bits stuffed at worst
    frames = 3 * (3 * 500 + 100 + 2 * 50)
    assert budget.worst == pytest.approx(frames * 135 / 1e6)


# ------------------------------------------------------------------ a scripted drive
class ScriptedDrive:
    """An ODrive node as its DBC describes it: replies built by cantools, every frame
    the host sends decoded by cantools."""

    def __init__(self, bus: can.BusABC, fw: p.Firmware, node: int = 0) -> None:
        self.bus, self.db, self.node, self.fw = bus, DBC[fw], node, fw
        self.seen: list[tuple[str, dict[str, Any]]] = []
        self.state, self.error = 1, 0
        self.sdo: dict[int, int] = {}
        self.ignore_versions = 0
        """Get_Version requests left unanswered (lost answers on a loaded bus)."""
        self.ignore_sdo = 0
        """SDO reads left unanswered."""

    def send(self, name: str, **values: Any) -> None:
        msg = self.db.get_message_by_name(f"Axis{self.node}_{name}")
        data = msg.encode({**{s.name: 0 for s in msg.signals}, **values})
        self.bus.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))

    def serve(self) -> None:
        while (frame := self.bus.recv(0.0)) is not None:
            try:
                msg = self.db.get_message_by_frame_id(frame.arbitration_id)
            except KeyError:  # not a message of this firmware (0.5 and Get_Version)
                continue
            name = msg.name.split("_", 1)[1]
            if frame.is_remote_frame:
                self.seen.append((name, {}))
                if name == "Get_Version" and self.ignore_versions:
                    self.ignore_versions -= 1
                elif name == "Get_Version" and self.fw is p.Firmware.V0_6:
                    self.send("Get_Version", Protocol_Version=2, Fw_Version_Major=0,
                              Fw_Version_Minor=6, Fw_Version_Revision=10)
                continue
            values = msg.decode(frame.data, decode_choices=False)
            self.seen.append((name, values))
            if name == "RxSdo" and self.ignore_sdo:
                self.ignore_sdo -= 1
            elif name == "RxSdo":
                self.send("TxSdo", Endpoint_ID=values["Endpoint_ID"],
                          Value=self.sdo.get(values["Endpoint_ID"], 0))
            elif name == "Set_Axis_State":
                self.state = values["Axis_Requested_State"]
            elif name == "Clear_Errors":
                self.error = 0

    def report(self, pos: float = 0.0, vel: float = 0.0, torque: float = 0.0) -> None:
        self.send("Heartbeat", Axis_Error=self.error, Axis_State=self.state)
        self.send("Get_Encoder_Estimates", Pos_Estimate=pos, Vel_Estimate=vel)
        if self.fw is p.Firmware.V0_6:
            self.send("Get_Torques", Torque_Estimate=torque, Torque_Target=torque)

    def sent(self, name: str) -> list[dict[str, Any]]:
        return [v for n, v in self.seen if n == name]


class Bench:
    def __init__(self, prof: Any, fw: p.Firmware = p.Firmware.V0_6) -> None:
        cfg = BusConfig(interface="virtual", channel=f"odrive-test-{next(_ids)}")
        self.host_bus, self.drive_bus = open_bus(cfg), open_bus(cfg)
        self.clock = SimulatedClock()
        link = open_link(prof, self.host_bus, now=self.clock.now)
        assert isinstance(link, OdriveLink)
        self.link, self.prof = link, prof
        self.drive = ScriptedDrive(self.drive_bus, fw)
        self.frame = 0

    def close(self) -> None:
        shutdown_bus(self.host_bus)
        shutdown_bus(self.drive_bus)

    def step(self, cmd: AxisCommand | None = None, *, report: bool = True) -> Any:
        t = self.prof.period_s
        self.link.publish(HostStatus(self.frame, self.frame, t, self.prof.mode,
                                     frozenset({Axis.PITCH}), t, FrameStats()))
        self.drive.serve()
        if report:
            self.drive.report()
        notes = list(self.link.receive(self.clock.now()))
        if cmd is not None:
            self.link.command(self.frame, cmd)
        self.link.flush()
        self.drive.serve()
        self.frame += 1
        self.clock.set(self.clock.now() + t)
        return self.link.axes[Axis.PITCH].state, notes


def gradient(k: float = 1751.26, b: float = 0.0, centre: float = 0.01, f: float = 5.0,
             control: ControlRequest | None = None) -> AxisCommand:
    return AxisCommand(Axis.PITCH, CommandMode.GRADIENT, Law.FEEL, k, b, f - k * centre,
                       centre, control, False)


@pytest.fixture
def bench() -> Any:
    b = Bench(from_dict(base()))
    yield b
    b.close()


def test_start_up_then_gradient_mode_on_the_wire(bench: Bench) -> None:
    state = None
    for _ in range(4):
        state, _ = bench.step()
    assert bench.link.drive_stage(Axis.PITCH) == "ready"
    d = bench.drive
    assert d.sent("Set_Controller_Mode") == [{"Control_Mode": 3, "Input_Mode": 1}]
    od = odrive_config(bench.prof).axes[Axis.PITCH]
    assert d.sent("Set_Limits")[0]["Velocity_Limit"] == pytest.approx(od.vel_limit_turns_per_s)
    assert state is not None and not state.engaged and not state.fault
    bench.step(gradient(control=ControlRequest.ENGAGE))
    assert d.state == p.AxisState.CLOSED_LOOP_CONTROL
    state, _ = bench.step(gradient())
    assert state.engaged and state.mode is CommandMode.GRADIENT
    # the law inverse from the frames as ODrive's DBC reads them
    pos_gain = d.sent("Set_Pos_Gain")[-1]["Pos_Gain"]
    vel = d.sent("Set_Vel_Gains")[-1]
    assert vel["Vel_Integrator_Gain"] == 0.0
    k, b = law_of(od.scale, Gains(pos_gain, vel["Vel_Gain"]))
    assert k == pytest.approx(1751.26, rel=1e-6)
    assert b == pytest.approx(171.04, rel=1e-6)  # b = 0 commanded + the drive's own damping
    sp = d.sent("Set_Input_Pos")[-1]
    assert sp["Input_Pos"] == pytest.approx(0.01 / 0.05)
    assert sp["Torque_FF"] == pytest.approx(-5.0 * 0.05 / (2 * 3.141592653589793), abs=5e-4)
    # gains only on change: two more frames of the same law send none
    n = len(d.sent("Set_Pos_Gain")) + len(d.sent("Set_Vel_Gains"))
    bench.step(gradient())
    bench.step(gradient())
    assert len(d.sent("Set_Pos_Gain")) + len(d.sent("Set_Vel_Gains")) == n
    assert len(d.sent("Set_Input_Pos")) >= 4  # every frame
    # legacy: the same position mode, pos_gain 0, the force in torque_ff (bumpless)
    bench.step(AxisCommand(Axis.PITCH, CommandMode.LEGACY, Law.FEEL, 0.0, 0.0, 20.0, 0.0,
                           None, True))
    assert d.sent("Set_Pos_Gain")[-1]["Pos_Gain"] == 0.0
    assert d.sent("Set_Controller_Mode") == [{"Control_Mode": 3, "Input_Mode": 1}]
    assert d.sent("Set_Input_Pos")[-1]["Torque_FF"] == pytest.approx(-20 * 0.05 / 6.283185, abs=5e-4)
    bench.step(gradient(control=ControlRequest.DISENGAGE))
    assert d.state == p.AxisState.IDLE


def test_drive_error_is_a_named_fault_and_rearm_clears_it(bench: Bench) -> None:
    for _ in range(4):
        bench.step()
    bench.drive.error = p.WATCHDOG_EXPIRED[p.Firmware.V0_6] | 0x20
    state, notes = bench.step()
    assert state.watchdog_latched and state.fault
    assert any("drive error DRV_FAULT|WATCHDOG_TIMER_EXPIRED" in n.detail for n in notes)
    state, _ = bench.step()
    assert state.fault  # latched until the re-arm policy says so: nothing automatic
    assert bench.drive.sent("Clear_Errors") == []
    bench.step(gradient(control=ControlRequest.REARM))
    assert bench.drive.sent("Clear_Errors")
    state, _ = bench.step()
    assert not state.fault and not state.watchdog_latched


def test_error_note_names_the_bits() -> None:
    b = Bench(from_dict(base()))
    try:
        for _ in range(4):
            b.step()
        b.drive.error = 0x20
        notes: list[Any] = []
        for _ in range(2):
            notes += b.step()[1]
        assert any("drive error DRV_FAULT" in n.detail for n in notes)
    finally:
        b.close()


def test_second_sender_and_lost_heartbeat(bench: Bench) -> None:
    for _ in range(4):
        bench.step()
    # a second host on our node's Set_Input_Pos id
    bench.drive.send("Set_Input_Pos", Input_Pos=1.0)
    bench.step()
    assert bench.link.axes[Axis.PITCH].foreign_count == 1
    # the drive goes silent: no state (the supervision's state timeout takes it to SAFE)
    bench.clock.set(bench.clock.now() + 0.1)
    state, _ = bench.step(report=False)
    assert state is None


def test_watchdog_read_back_over_sdo_refuses_when_off() -> None:
    prof = profile(watchdog_sdo_ids=[10, 11])
    b = Bench(prof)
    try:
        b.drive.sdo = {10: 0, 11: p.sdo_raw(0.05)}
        for _ in range(5):
            state, _ = b.step()
        assert b.link.drive_stage(Axis.PITCH) == "refused"
        assert state.fault
        b.step(gradient(control=ControlRequest.ENGAGE))
        assert b.drive.state == p.AxisState.IDLE  # never engaged
    finally:
        b.close()
    b = Bench(prof)
    try:
        b.drive.sdo = {10: 1, 11: p.sdo_raw(0.05)}
        for _ in range(5):
            state, _ = b.step()
        assert b.link.drive_stage(Axis.PITCH) == "ready" and not state.fault
        assert [v["Endpoint_ID"] for v in b.drive.sent("RxSdo")] == [10, 11]
    finally:
        b.close()


def test_firmware_0_5_layout_after_no_version_answer() -> None:
    prof = profile(firmware="0.5", torque_msg_rate_ms=0)
    b = Bench(prof, p.Firmware.V0_5)
    try:
        frames = math.ceil(ANSWER_TRIES * ANSWER_TIMEOUT_S / prof.period_s) + 2 * ANSWER_TRIES  # (a frame each, for the stamps)
        for _ in range(frames):  # Get_Version unanswered ANSWER_TRIES times
            state, _ = b.step()
        assert b.link.firmware(Axis.PITCH) is p.Firmware.V0_5
        assert b.link.drive_stage(Axis.PITCH) == "ready" and state is not None
    finally:
        b.close()
    b = Bench(profile(), p.Firmware.V0_5)  # declared 0.6, the drive is 0.5: refused
    try:
        for _ in range(frames):
            b.step()
        assert b.link.drive_stage(Axis.PITCH) == "refused"
    finally:
        b.close()


def test_a_drive_powered_after_the_daemon_is_waited_for_not_judged_0_5() -> None:
    """No frame from the drive for 2 s (it is off): no Get_Version is asked and nothing
    is decided; once its heartbeat is heard, it is identified as the 0.6 it is."""
    prof = profile()
    b = Bench(prof)
    try:
        for _ in range(round(2.0 / prof.period_s)):
            b.link.publish(HostStatus(b.frame, b.frame, prof.period_s, prof.mode,
                                      frozenset({Axis.PITCH}), prof.period_s, FrameStats()))
            b.link.flush()
            b.frame += 1
            b.clock.set(b.clock.now() + prof.period_s)
        assert b.link.drive_stage(Axis.PITCH) == "identify"
        b.drive.serve()
        assert b.drive.seen == []  # asked nothing of a drive not there
        for _ in range(4):
            state, _ = b.step()
        assert b.link.firmware(Axis.PITCH) is p.Firmware.V0_6
        assert b.link.drive_stage(Axis.PITCH) == "ready" and state is not None
    finally:
        b.close()


def test_one_lost_version_answer_is_asked_again() -> None:
    """The first Get_Version answer lost (a loaded bus): asked again after
    ANSWER_TIMEOUT_S, and the second answer identifies the 0.6 drive."""
    prof = profile()
    b = Bench(prof)
    try:
        b.drive.ignore_versions = ANSWER_TRIES - 1
        frames = math.ceil(ANSWER_TRIES * ANSWER_TIMEOUT_S / prof.period_s) + 4
        for _ in range(frames):
            state, _ = b.step()
        assert len(b.drive.sent("Get_Version")) == ANSWER_TRIES
        assert b.link.firmware(Axis.PITCH) is p.Firmware.V0_6
        assert b.link.drive_stage(Axis.PITCH) == "ready" and state is not None
    finally:
        b.close()


# ------------------------------------------------------------------ the third-party mock
@pytest.mark.asyncio
async def test_handshake_against_odrive_can_mock() -> None:
    """odrive_can's ODriveCANMock (heartbeat 5 Hz, encoder 10 Hz, echoes RTRs with
    zeros): the link identifies it as 0.6, configures it, and engages it."""
    from odrive_can.mock import ODriveCANMock

    data = copy.deepcopy(base())
    data.update(period_s=0.1, state_timeout_s=1.0)
    data["loader"].update(sample_period_s=0.001, state_period_s=0.1, watchdog_timeout_s=1.0)
    data["odrive"]["axes"]["pitch"].update(encoder_msg_rate_ms=100, torque_msg_rate_ms=0,
                                           heartbeat_msg_rate_ms=200, watchdog_timeout_s=0.5)
    prof = from_dict(data)
    cfg = BusConfig(interface="virtual", channel=f"odrive-mock-{next(_ids)}")
    host = open_bus(cfg)
    mock = ODriveCANMock(axis_id=0, can_bus=open_bus(cfg))
    loop_time = asyncio.get_running_loop().time
    link = open_link(prof, host, now=loop_time)
    assert isinstance(link, OdriveLink)
    task = asyncio.create_task(mock.main())
    frame = 0
    engaged = False
    try:
        async with asyncio.timeout(20):
            while not engaged:
                link.publish(HostStatus(frame, frame, 0.1, prof.mode, frozenset({Axis.PITCH}),
                                        0.1, FrameStats()))
                link.receive(loop_time())
                st = link.axes[Axis.PITCH].state
                ctl = ControlRequest.ENGAGE if st is not None and frame % 10 == 0 else None
                link.command(frame, gradient(control=ctl) if st is not None else
                             AxisCommand(Axis.PITCH, prof.mode, Law.NONE, 0, 0, 0, 0, None, False))
                link.flush()
                engaged = st is not None and st.engaged
                frame += 1
                await asyncio.sleep(0.05)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        mock.notifier.stop()
        shutdown_bus(mock.bus)
        shutdown_bus(host)
    assert link.drive_stage(Axis.PITCH) == "ready"
    assert mock.odrive.axis_state == "CLOSED_LOOP_CONTROL"
    assert mock.odrive.control_mode == "POSITION_CONTROL" and mock.odrive.input_mode == "PASSTHROUGH"


def test_feel_loop_engages_a_drive_through_the_link() -> None:
    """The frame loop as the daemon builds it (links.open_link) with the scripted drive:
    the supervision engages it (RUNNING, the drive in CLOSED_LOOP_CONTROL), and a drive
    error puts the axis on the safe law, latched for the operator."""
    from loader_rt.runtime.loop import FeelLoop
    from loader_rt.runtime.scheduler import FrameTick

    b = Bench(from_dict(base()))
    try:
        loop = FeelLoop(b.prof, b.host_bus, clock=b.clock, link=b.link, rearm_attempts=0)
        t = b.prof.period_s

        def frame(n: int) -> None:
            b.clock.set(n * t)
            b.drive.serve()
            b.drive.report()
            loop.frame(FrameTick(n, n * t, n * t, 0))
            loop.flush()
            b.drive.serve()

        n = 0
        while not loop.confirmed and n < 100:
            frame(n)
            n += 1
        assert loop.confirmed and b.drive.state == p.AxisState.CLOSED_LOOP_CONTROL
        b.drive.error = 0x20  # DRV_FAULT
        for k in range(5):
            frame(n + k)
        assert loop.axes[Axis.PITCH].phase.value in ("safe", "latched")
        assert any("DRV_FAULT" in e.detail for e in loop.events)
    finally:
        b.close()


def test_a_lost_sdo_answer_is_asked_again_then_the_watchdog_is_read() -> None:
    """The first two answers to the watchdog's SDO read lost: each read asked again
    after ANSWER_TIMEOUT_S, and the third answer is the drive's watchdog read back (not
    the declared value trusted)."""
    prof = profile(watchdog_sdo_ids=[10, 11])
    b = Bench(prof)
    try:
        b.drive.sdo = {10: 1, 11: p.sdo_raw(0.05)}
        b.drive.ignore_sdo = ANSWER_TRIES - 1
        frames = math.ceil(ANSWER_TRIES * ANSWER_TIMEOUT_S / prof.period_s) + 2 * ANSWER_TRIES
        notes = []
        for _ in range(frames):
            state, said = b.step()
            notes += [n.detail for n in said]
        assert b.link.drive_stage(Axis.PITCH) == "ready" and not state.fault
        assert [v["Endpoint_ID"] for v in b.drive.sent("RxSdo")] == [10] * ANSWER_TRIES + [11]
        assert any("watchdog on, 0.05 s (read back over SDO)" in n for n in notes), notes
    finally:
        b.close()
