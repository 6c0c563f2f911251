"""The CANSimple layouts of loader_rt.odrive.protocol held against ODrive's own DBCs
(odrive-can's odrive-cansimple-0.6.10.dbc and -0.5.6.dbc, decoded by cantools): every
message both ways, ids ``node << 5 | cmd``, values, quantisation and saturation."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from odrive_dbc import DBC  # the tests' folder: ODrive's DBCs from odrive-can

from loader_rt.odrive import protocol as p

# our field name -> the DBC's signal, per message (order of the named tuples)
SIGNALS = {
    "Set_Axis_State": ("Axis_Requested_State",),
    "Get_Encoder_Estimates": ("Pos_Estimate", "Vel_Estimate"),
    "Set_Controller_Mode": ("Control_Mode", "Input_Mode"),
    "Set_Input_Pos": ("Input_Pos", "Vel_FF", "Torque_FF"),
    "Set_Input_Torque": ("Input_Torque",),
    "Set_Limits": ("Velocity_Limit", "Current_Limit"),
    "Set_Pos_Gain": ("Pos_Gain",),
    "Set_Vel_Gains": ("Vel_Gain", "Vel_Integrator_Gain"),
    "Get_Version": ("Protocol_Version", "Hw_Version_Major", "Hw_Version_Minor",
                    "Hw_Version_Variant", "Fw_Version_Major", "Fw_Version_Minor",
                    "Fw_Version_Revision", "Fw_Version_Unreleased"),
    "Get_Error": ("Active_Errors", "Disarm_Reason"),
    "RxSdo": ("Opcode", "Endpoint_ID", "Value"),
    "TxSdo": ("Endpoint_ID", "Value"),
    "Clear_Errors": ("Identify",),
    "Get_Torques": ("Torque_Target", "Torque_Estimate"),
}
HEARTBEAT = {
    p.Firmware.V0_6: ("Axis_Error", "Axis_State", "Procedure_Result", "Trajectory_Done_Flag",
                      None, None, None),
    p.Firmware.V0_5: ("Axis_Error", "Axis_State", None, "Trajectory_Done_Flag",
                      "Motor_Error_Flag", "Encoder_Error_Flag", "Controller_Error_Flag"),
}

CASES = [(fw, lay) for fw in p.Firmware for lay in p.LAYOUTS[fw].values()]


def _signals(fw: p.Firmware, lay: p.Layout) -> tuple[str | None, ...]:
    if lay.cmd == p.Cmd.HEARTBEAT:
        return HEARTBEAT[fw]
    if lay.length == 0:  # 0.5's Clear_Errors: no data
        return (None,) * len(lay.fields)
    return SIGNALS[lay.name]


def _sample(lay: p.Layout) -> tuple[float | int, ...]:
    """A value per field that the wire carries exactly (float32, the field's range)."""
    out: list[float | int] = []
    for i, f in enumerate(lay.fields):
        if not f.bits:
            out.append(0)
        elif f.kind == "f":
            out.append(struct.unpack("<f", struct.pack("<f", 1.5 + 2.25 * i))[0])
        elif f.kind == "s":
            out.append(-(i + 3) * f.scale * 7)
        else:
            out.append(min((1 << f.bits) - 1, 3 + 5 * i))
    return tuple(out)


@pytest.mark.parametrize(("fw", "lay"), CASES, ids=[f"{fw.value}-{lay.name}" for fw, lay in CASES])
@pytest.mark.parametrize("node", [0, 3, 7], ids=["node0", "node3", "node7"])
def test_every_layout_is_the_upstream_dbc_message(fw: p.Firmware, lay: p.Layout, node: int) -> None:
    db = DBC[fw]
    up = db.get_message_by_name(f"Axis{node}_{lay.name}")
    assert up.frame_id == p.arbitration_id(node, lay.cmd) == node << 5 | lay.cmd
    assert up.length == lay.length
    values = _sample(lay)
    arb_id, data = p.encode(fw, node, lay.type(*values))
    assert arb_id == up.frame_id and len(data) == up.length
    names = _signals(fw, lay)
    decoded = up.decode(data, decode_choices=False)
    ours = {n for n in names if n is not None}
    assert ours <= set(decoded)
    assert all(decoded[n] == 0 for n in set(decoded) - ours)  # reserved bytes stay 0
    for name, v in zip(names, values, strict=True):
        if name is not None:
            assert decoded[name] == pytest.approx(v, abs=1e-9), name
    # and back: the DBC's own encoding decodes to the same named tuple
    up_data = up.encode({**{sig.name: 0 for sig in up.signals},
                         **{n: v for n, v in zip(names, values, strict=True) if n is not None}})
    assert p.decode(fw, lay.cmd, up_data) == pytest.approx(tuple(values), abs=1e-9)


@given(pos=st.floats(-1e4, 1e4, width=32), vel=st.floats(-40, 40), torque=st.floats(-40, 40))
def test_set_input_pos_quantises_and_saturates_as_the_dbc(pos: float, vel: float, torque: float) -> None:
    arb_id, data = p.encode(p.Firmware.V0_6, 2, p.SetInputPos(pos, vel, torque))
    up = DBC[p.Firmware.V0_6].get_message_by_frame_id(arb_id).decode(data)
    assert up["Input_Pos"] == pos
    for key, v in (("Vel_FF", vel), ("Torque_FF", torque)):
        want = max(-32.768, min(32.767, round(v / 0.001) * 0.001))
        assert up[key] == pytest.approx(want, abs=1e-9)
        assert abs(up[key] - v) <= 0.0005 + 1e-9 or abs(v) > 32.767


def test_heartbeat_and_errors_decode_by_firmware() -> None:
    for fw, bit in p.WATCHDOG_EXPIRED.items():
        up = DBC[fw].get_message_by_name("Axis1_Heartbeat")
        data = up.encode({**{s.name: 0 for s in up.signals}, "Axis_Error": bit | 1,
                          "Axis_State": 8, "Trajectory_Done_Flag": 1})
        hb = p.decode(fw, p.Cmd.HEARTBEAT, data)
        assert hb.axis_state == p.AxisState.CLOSED_LOOP_CONTROL and hb.trajectory_done == 1
        names = p.error_names(fw, hb.axis_error)
        assert "WATCHDOG_TIMER_EXPIRED" in names
        choices = up.get_signal_by_name("Axis_Error").choices
        assert names == "|".join(str(c) for v, c in sorted(choices.items())
                                 if v and hb.axis_error & v)


def test_enums_are_the_dbc_choices() -> None:
    for fw in p.Firmware:
        db = DBC[fw]
        hb = db.get_message_by_name("Axis0_Heartbeat")
        assert {v: str(c) for v, c in hb.get_signal_by_name("Axis_Error").choices.items()
                if v} == dict(p.AXIS_ERRORS[fw])
        states = hb.get_signal_by_name("Axis_State").choices
        assert all(p.AxisState[str(c)] == v for v, c in states.items())
        mode = db.get_message_by_name("Axis0_Set_Controller_Mode")
        for sig, enum in (("Control_Mode", p.ControlMode), ("Input_Mode", p.InputMode)):
            assert {v: str(c) for v, c in mode.get_signal_by_name(sig).choices.items()} == \
                {m.value: m.name for m in enum}


def test_firmware_differences() -> None:
    assert not p.has(p.Firmware.V0_5, p.Version) and p.has(p.Firmware.V0_6, p.Version)
    assert not p.has(p.Firmware.V0_5, p.Torques) and not p.has(p.Firmware.V0_5, p.TxSdo)
    with pytest.raises(ValueError, match=r"0\.5 has no Torques"):
        p.encode(p.Firmware.V0_5, 0, p.Torques(0.0, 0.0))
    assert p.encode(p.Firmware.V0_5, 1, p.ClearErrors())[1] == b""
    with pytest.raises(ValueError, match="expected 8"):
        p.decode(p.Firmware.V0_6, p.Cmd.HEARTBEAT, b"\x00")
    assert p.split_id(p.arbitration_id(63, 31)) == (63, 31)
    with pytest.raises(ValueError):
        p.arbitration_id(64, 1)
    assert p.sdo_float(p.sdo_raw(0.25)) == 0.25 and math.isnan(p.sdo_float(0x7FC00000))
