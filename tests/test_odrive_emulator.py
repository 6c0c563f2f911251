"""The emulated ODrive against the other end: every host frame built by cantools from
ODrive's own DBC (odrive-can), every frame the drive sends decoded by it, on a real
python-can virtual bus; the drive's law checked against the closed form of its
cascaded loop, its integrator, watchdog, errors and rates."""

from __future__ import annotations

import itertools
import math
import re
from typing import Any

import can
import pytest
from odrive_dbc import DBC, base, profile  # the tests' folder: ODrive's DBCs, profile

from loader_rt.bus import open_bus, shutdown_bus
from loader_rt.config import BusConfig, from_dict
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis
from loader_rt.odrive import protocol as p
from loader_rt.odrive.config import odrive_config
from loader_rt.odrive.law import Gains
from loader_rt.plant.drive_faults import parse_drive_fault
from loader_rt.plant.dynamics import ConstantPilot, PlantParams, PlantState
from loader_rt.plant.odrive_drive import (
    DEFAULT_VEL_LIMIT_TURNS_PER_S,
    INTEGRATOR_DECAY,
    DriveWatchdog,
    EmulatedAxis,
)
from loader_rt.plant.odrive_node import EmulatedOdrive

_ids = itertools.count()
DT = 0.001  # the profile's sample period (the drive's estimates every 1 ms)


class Host:
    """A host speaking CANSimple through ODrive's DBC (cantools encodes and decodes)."""

    def __init__(self, prof: Any, fw: p.Firmware = p.Firmware.V0_6, **drive: Any) -> None:
        cfg = BusConfig(interface="virtual", channel=f"odemu-{next(_ids)}")
        self.bus, self.drive_bus = open_bus(cfg), open_bus(cfg)
        self.db, self.fw = DBC[fw], fw
        self.node = EmulatedOdrive(prof, self.drive_bus, time_origin_s=0.0, **drive)
        self.k = 0
        self.got: list[tuple[float, str, dict[str, Any]]] = []

    def close(self) -> None:
        shutdown_bus(self.bus)
        shutdown_bus(self.drive_bus)

    def send(self, name: str, **values: Any) -> None:
        msg = self.db.get_message_by_name(f"Axis0_{name}")
        data = msg.encode({**{s.name: 0 for s in msg.signals}, **values})
        self.bus.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))

    def rtr(self, name: str) -> None:
        msg = self.db.get_message_by_name(f"Axis0_{name}")
        self.bus.send(can.Message(arbitration_id=msg.frame_id, is_remote_frame=True,
                                  dlc=msg.length, is_extended_id=False))

    def run(self, seconds: float) -> None:
        """The drive's samples over ``seconds``; every frame it sends decoded."""
        for _ in range(round(seconds / DT)):
            t = self.k * DT
            self.node.sample(t)
            self.k += 1
            while (frame := self.bus.recv(0.0)) is not None:
                msg = self.db.get_message_by_frame_id(frame.arbitration_id)
                self.got.append((t, msg.name.split("_", 1)[1],
                                 msg.decode(frame.data, decode_choices=False)))

    def last(self, name: str) -> dict[str, Any]:
        return [v for _, n, v in self.got if n == name][-1]

    def count(self, name: str) -> int:
        return sum(1 for _, n, _ in self.got if n == name)

    def arm(self, pos_gain: float, vel_gain: float, *, vel_limit: float = 200.0,
            integrator: float = 0.0) -> None:
        self.send("Set_Controller_Mode", Control_Mode=3, Input_Mode=1)
        self.send("Set_Limits", Velocity_Limit=vel_limit, Current_Limit=60.0)
        self.send("Set_Pos_Gain", Pos_Gain=pos_gain)
        self.send("Set_Vel_Gains", Vel_Gain=vel_gain, Vel_Integrator_Gain=integrator)
        self.send("Set_Axis_State", Axis_Requested_State=8)


@pytest.fixture
def host() -> Any:
    h = Host(from_dict(base()))
    yield h
    h.close()


def test_rates_version_and_idle_at_power_up(host: Host) -> None:
    host.rtr("Get_Version")
    host.run(0.1)
    v = host.last("Get_Version")
    assert (v["Fw_Version_Major"], v["Fw_Version_Minor"], v["Fw_Version_Revision"]) == (0, 6, 10)
    # configured rates: heartbeat 10 ms, estimates and torques 1 ms (100 ms of samples)
    assert host.count("Heartbeat") == 10
    assert host.count("Get_Encoder_Estimates") == 100 and host.count("Get_Torques") == 100
    hb = host.last("Heartbeat")
    assert hb["Axis_State"] == p.AxisState.IDLE and hb["Axis_Error"] == 0
    assert host.last("Get_Torques")["Torque_Estimate"] == 0.0  # disarmed: no torque


def test_firmware_0_5_does_not_answer_get_version() -> None:
    h = Host(profile(firmware="0.5", torque_msg_rate_ms=0), p.Firmware.V0_5)
    try:
        h.bus.send(can.Message(arbitration_id=0x000, is_remote_frame=True, dlc=8,
                               is_extended_id=False))
        h.run(0.05)
        assert h.count("Heartbeat") == 5 and h.count("Get_Encoder_Estimates") == 50
        assert not any(n == "Get_Version" for _, n, _ in h.got)
    finally:
        h.close()


@pytest.mark.parametrize("torque_ff", [0.12345, -0.3336], ids=["pos", "neg"])
def test_torque_is_the_cascaded_law_with_torque_ff_quantised(torque_ff: float) -> None:
    """A pilot pushes, the drive renders K and b: the torque it reports is ODrive's
    published law of the estimates it reports, with Torque_FF at the wire's 1 mNm."""
    h = Host(from_dict(base()), pilot={Axis.PITCH: ConstantPilot(30.0)})
    try:
        pos_gain, vel_gain, input_pos = 30.0, 0.05, 0.02
        h.arm(pos_gain, vel_gain)
        h.run(0.002)
        h.send("Set_Input_Pos", Input_Pos=input_pos, Vel_FF=0.0, Torque_FF=torque_ff)
        h.run(0.05)
        est, trq = h.last("Get_Encoder_Estimates"), h.last("Get_Torques")
        ff = round(torque_ff * 1000) / 1000
        law = ff - vel_gain * pos_gain * (est["Pos_Estimate"] - input_pos) \
            - vel_gain * est["Vel_Estimate"]
        assert est["Vel_Estimate"] != 0.0  # the stick moves: the damping term counts
        assert trq["Torque_Estimate"] == pytest.approx(law, abs=2e-6)  # float32 frames
        assert abs(ff - torque_ff) > 4e-5  # the quantisation is visible at this tolerance
        assert h.last("Heartbeat")["Axis_State"] == 8
    finally:
        h.close()


def test_default_vel_limit_clips_the_spring(host: Host) -> None:
    """Without Set_Limits ODrive's 2 turn/s clamps vel_des: far from input_pos the
    torque is vel_gain (2 - vel), not the spring's."""
    host.send("Set_Pos_Gain", Pos_Gain=100.0)
    host.send("Set_Vel_Gains", Vel_Gain=0.05, Vel_Integrator_Gain=0.0)
    host.send("Set_Axis_State", Axis_Requested_State=8)
    host.run(0.001)
    host.send("Set_Input_Pos", Input_Pos=1.0, Vel_FF=0.0, Torque_FF=0.0)
    host.run(0.002)
    est, trq = host.last("Get_Encoder_Estimates"), host.last("Get_Torques")
    assert trq["Torque_Estimate"] == pytest.approx(
        0.05 * (DEFAULT_VEL_LIMIT_TURNS_PER_S - est["Vel_Estimate"]), rel=1e-5)
    assert trq["Torque_Estimate"] < 0.05 * 100.0 * 0.9  # the spring alone would be ~5 Nm


def _held_axis(**od: Any) -> EmulatedAxis:
    """One drive on a stick too heavy to move (the loop's error stays put)."""
    cfg = odrive_config(profile(**od)).axes[Axis.PITCH]
    return EmulatedAxis(cfg, PlantParams(mass_kg=1e12, hardware_damping_n_s_per_m=0.0,
                                         inner_step_s=1 / 8000), ConstantPilot(0.0))


def test_integrator_grows_and_decays_while_clamped() -> None:
    d = _held_axis()
    d.handle(p.SetLimits(200.0, 60.0), 0.0)
    d.handle(p.SetPosGain(10.0), 0.0)
    d.handle(p.SetVelGains(0.01, 2.0), 0.0)
    d.handle(p.SetAxisState(p.AxisState.CLOSED_LOOP_CONTROL), 0.0)
    d.handle(p.SetInputPos(0.5, 0.0, 0.0), 0.0)
    h = d.period_s
    for i in range(80):
        d.control_period(i * h, (i + 1) * h)
    v_err = 10.0 * 0.5  # pos_gain (input_pos - pos), the stick still
    assert d.integrator_nm == pytest.approx(80 * 2.0 * h * v_err, rel=1e-9)
    # a tiny torque limit binds: the integrator decays by 0.99 a period
    d.handle(p.SetLimits(200.0, 0.001), 0.0)
    before = d.integrator_nm
    for i in range(80, 90):
        d.control_period(i * h, (i + 1) * h)
    assert d.integrator_nm == pytest.approx(before * INTEGRATOR_DECAY ** 10, rel=1e-9)
    assert d.torque_nm()[0] == pytest.approx(0.001 * 0.083)


def test_entering_closed_loop_holds_the_stick_where_it_is() -> None:
    d = _held_axis(zero_turns=3.0)
    d.stick = PlantState(position_m=0.01)
    d.handle(p.SetAxisState(p.AxisState.CLOSED_LOOP_CONTROL), 0.0)
    assert d.input_pos == pytest.approx(3.0 + 0.01 / 0.05)
    assert d.torque_nm()[0] == pytest.approx(0.0, abs=1e-12)


def test_watchdog_fed_by_setpoints_disarms_with_its_bit(host: Host) -> None:
    host.arm(30.0, 0.05)
    for _ in range(5):  # setpoints every 31 ms keep it armed
        host.send("Set_Input_Pos", Input_Pos=0.0, Vel_FF=0.0, Torque_FF=0.0)
        host.run(0.031)
    assert host.last("Heartbeat")["Axis_State"] == 8
    host.send("Set_Input_Pos", Input_Pos=0.0, Vel_FF=0.0, Torque_FF=0.0)
    fed = host.k * DT  # the sample that takes it: the last feed
    host.rtr("Get_Encoder_Estimates")  # an RTR is not a setpoint: no feed
    host.run(0.15)
    hb = [(t, v) for t, n, v in host.got if n == "Heartbeat" and t >= fed]
    idle = [t for t, v in hb if v["Axis_State"] == p.AxisState.IDLE]
    assert idle and idle[0] - fed <= 0.1 + 0.010 + 1e-9  # timeout, then the next heartbeat
    assert all(v["Axis_State"] == 8 for t, v in hb if t < fed + 0.1 - 1e-9)
    bits = host.last("Heartbeat")["Axis_Error"]
    assert bits == p.WATCHDOG_EXPIRED[p.Firmware.V0_6]
    assert host.last("Heartbeat")["Procedure_Result"] == 3  # DISARMED
    host.rtr("Get_Error")
    host.run(0.002)
    assert host.last("Get_Error")["Disarm_Reason"] == bits


def test_error_disarms_refuses_closed_loop_until_cleared(host: Host) -> None:
    host.arm(30.0, 0.05)
    host.run(0.01)
    host.node.fail(Axis.PITCH, 0x20)  # DRV_FAULT
    host.run(0.011)
    hb = host.last("Heartbeat")
    assert hb["Axis_State"] == 1 and hb["Axis_Error"] == 0x20
    host.send("Set_Axis_State", Axis_Requested_State=8)
    host.run(0.011)
    assert host.last("Heartbeat")["Axis_State"] == 1  # refused with the error active
    host.send("Clear_Errors", Identify=0)
    host.run(0.011)
    assert host.last("Heartbeat") == {**hb, "Axis_Error": 0, "Procedure_Result": 0}
    host.send("Set_Axis_State", Axis_Requested_State=8)
    host.run(0.011)
    assert host.last("Heartbeat")["Axis_State"] == 8


def test_overspeed_disarms() -> None:
    h = Host(from_dict(base()), pilot={Axis.PITCH: ConstantPilot(200.0)})
    try:
        h.arm(0.0, 0.0, vel_limit=1.0)  # no law: the pilot accelerates the stick
        h.send("Set_Input_Pos", Input_Pos=0.0, Vel_FF=0.0, Torque_FF=0.0)
        h.run(0.05)
        assert h.last("Heartbeat")["Axis_Error"] == 0x8000  # VELOCITY_LIMIT_VIOLATION
        assert h.last("Heartbeat")["Axis_State"] == 1
    finally:
        h.close()


def test_watchdog_read_over_sdo() -> None:
    h = Host(profile(watchdog_sdo_ids=[10, 11]),
             watchdog={Axis.PITCH: DriveWatchdog(True, 0.08)})
    try:
        h.send("RxSdo", Opcode=0, Endpoint_ID=10, Value=0)
        h.run(0.001)
        assert h.last("TxSdo")["Endpoint_ID"] == 10 and h.last("TxSdo")["Value"] == 1
        h.send("RxSdo", Opcode=0, Endpoint_ID=11, Value=0)
        h.run(0.001)
        assert p.sdo_float(int(h.last("TxSdo")["Value"])) == pytest.approx(0.08)
        h.send("RxSdo", Opcode=0, Endpoint_ID=99, Value=0)
        n = h.count("TxSdo")
        h.run(0.002)
        assert h.count("TxSdo") == n  # not an endpoint it holds: no answer
    finally:
        h.close()


def test_estop_and_torque_mode_keep_the_velocity_limit(host: Host) -> None:
    host.send("Set_Controller_Mode", Control_Mode=1, Input_Mode=1)
    host.send("Set_Limits", Velocity_Limit=0.5, Current_Limit=60.0)
    host.send("Set_Vel_Gains", Vel_Gain=0.02, Vel_Integrator_Gain=0.0)
    host.send("Set_Axis_State", Axis_Requested_State=8)
    host.send("Set_Input_Torque", Input_Torque=1.0)
    host.run(0.002)
    # at rest the velocity limit allows vel_gain x vel_limit (enable_torque_mode_vel_limit)
    assert host.last("Get_Torques")["Torque_Estimate"] == pytest.approx(0.02 * 0.5, rel=0.05)
    host.rtr("Estop")
    host.run(0.011)
    assert host.last("Heartbeat")["Axis_Error"] == 0x2000000 and \
        host.last("Heartbeat")["Axis_State"] == 1
    assert math.isclose(host.last("Get_Torques")["Torque_Estimate"], 0.0)


def test_law_gains_from_the_link_render_k_and_b() -> None:
    """The link's gains (pos_gain = K_rot / b_rot, vel_gain = b_rot) in the drive: the
    force on a still stick 1 cm off centre is K x (the closed form, N)."""
    prof = from_dict(base())
    od = odrive_config(prof).axes[Axis.PITCH]
    sc = od.scale
    k, b = 1751.26, 171.04
    g = Gains(sc.k_rot(k) / sc.b_rot(b), sc.b_rot(b))
    d = _held_axis()
    d.handle(p.SetLimits(od.vel_limit_turns_per_s, 60.0), 0.0)
    d.handle(p.SetPosGain(g.pos_gain_per_s), 0.0)
    d.handle(p.SetVelGains(g.vel_gain_nm_s_per_turn, 0.0), 0.0)
    d.stick = PlantState(position_m=0.01)
    d.handle(p.SetAxisState(p.AxisState.CLOSED_LOOP_CONTROL), 0.0)
    d.handle(p.SetInputPos(sc.turns(0.0), 0.0, 0.0), 0.0)
    assert d.force_n() == pytest.approx(k * 0.01, rel=1e-9)


def test_bad_frames_are_counted_not_obeyed(host: Host) -> None:
    """A short Set_Input_Pos, an extended id, another node, a drive's message on our
    node (another device with our id): counted or ignored, never a crash or a setpoint."""
    host.arm(30.0, 0.05)
    host.run(0.002)
    sp = DBC[p.Firmware.V0_6].get_message_by_name("Axis0_Set_Input_Pos")
    host.bus.send(can.Message(arbitration_id=sp.frame_id, data=b"\x00\x00\x80", is_extended_id=False))
    host.bus.send(can.Message(arbitration_id=sp.frame_id, data=bytes(8), is_extended_id=True))
    host.bus.send(can.Message(arbitration_id=1 << 5 | 0x0C, data=bytes(8), is_extended_id=False))
    host.send("Heartbeat", Axis_Error=0, Axis_State=1)
    before = host.node.drive(Axis.PITCH).input_pos
    host.run(0.002)
    node = host.node
    assert node.rx_errors == {"malformed": 1, "not_a_host_command": 1}
    assert node.drive(Axis.PITCH).input_pos == before and node.drive(Axis.PITCH).armed


# ---------------------------------------------------------- plant --drive-fault (campaigns)

@pytest.mark.parametrize("spec, message", [
    ("FOO@1", "use KIND@SECONDS"), ("DRV_FAULT", "use KIND@SECONDS"),
    ("DRV_FAULT@x", "not a time"), ("DRV_FAULT@-1", "[0, 1e6)"),
])
def test_drive_fault_specs_are_one_line_refusals(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        parse_drive_fault(spec)
    assert "\n" not in str(err.value)


def test_drive_fault_names_are_checked_against_the_firmware() -> None:
    prof = from_dict(base())
    parse_drive_fault("DRV_FAULT@1").check(prof, [Axis.PITCH])
    with pytest.raises(ConfigError, match=re.escape("not an axis error of ODrive firmware 0.6")):
        parse_drive_fault("MOTOR_FAILED@1").check(prof, [Axis.PITCH])  # a 0.5 name


def test_drive_fault_raises_the_error_bit_once_at_its_time() -> None:
    fault = parse_drive_fault("DRV_FAULT@0.05")
    h = Host(from_dict(base()), after_sample=lambda now: fault.after_sample(now))
    try:
        fault.bind(h.node, [Axis.PITCH])
        h.arm(20.0, 0.1)
        h.run(0.04)
        assert h.last("Heartbeat")["Axis_State"] == 8 and h.last("Heartbeat")["Axis_Error"] == 0
        h.run(0.03)
        assert h.last("Heartbeat")["Axis_State"] == 1 and h.last("Heartbeat")["Axis_Error"] == 0x20
        h.send("Clear_Errors")
        h.send("Set_Axis_State", Axis_Requested_State=8)
        h.run(0.03)  # raised once: cleared, the drive arms again
        assert h.last("Heartbeat")["Axis_State"] == 8 and h.last("Heartbeat")["Axis_Error"] == 0
    finally:
        h.close()


@pytest.mark.parametrize("kind, stopped", [
    ("heartbeat-lost", {"Heartbeat"}),
    ("estimates-lost", {"Get_Encoder_Estimates", "Get_Torques"}),
])
def test_drive_fault_stops_a_stream_from_its_time(kind: str, stopped: set[str]) -> None:
    fault = parse_drive_fault(f"{kind}@0.05")
    h = Host(from_dict(base()), silence=fault.silence)
    try:
        fault.bind(h.node, [Axis.PITCH])
        h.run(0.05)
        before = {n for _, n, _ in h.got}
        assert stopped <= before
        n = len(h.got)
        h.run(0.05)
        after = {name for _, name, _ in h.got[n:]}
        assert not stopped & after and after  # the other messages go on
    finally:
        h.close()
