"""FlightGear's native packets as ctypes structures: an independent route to
the wire layout, transcribed from the C headers (net_fdm.hxx v24,
net_ctrls.hxx v27). ctypes lays the fields out with the platform C
compiler's natural alignment, so a padding slip in loader_rt.flight.fgnet's
hand-written table shows up as an offset mismatch. Used by the layout tests
and by the JSBSim peer process (tests/fg_peer.py) to read our controls.
"""

from __future__ import annotations

import ctypes as C

u32, i32, f32, f64 = C.c_uint32, C.c_int32, C.c_float, C.c_double


class FGNetFDM(C.BigEndianStructure):
    _fields_ = [
        ("version", u32), ("padding", u32),
        ("longitude", f64), ("latitude", f64), ("altitude", f64),
        ("agl", f32), ("phi", f32), ("theta", f32), ("psi", f32), ("alpha", f32), ("beta", f32),
        ("phidot", f32), ("thetadot", f32), ("psidot", f32), ("vcas", f32), ("climb_rate", f32),
        ("v_north", f32), ("v_east", f32), ("v_down", f32),
        ("v_wind_body_north", f32), ("v_wind_body_east", f32), ("v_wind_body_down", f32),
        ("A_X_pilot", f32), ("A_Y_pilot", f32), ("A_Z_pilot", f32),
        ("stall_warning", f32), ("slip_deg", f32),
        ("num_engines", u32), ("eng_state", u32 * 4), ("rpm", f32 * 4), ("fuel_flow", f32 * 4),
        ("fuel_px", f32 * 4), ("egt", f32 * 4), ("cht", f32 * 4), ("mp_osi", f32 * 4),
        ("tit", f32 * 4), ("oil_temp", f32 * 4), ("oil_px", f32 * 4),
        ("num_tanks", u32), ("fuel_quantity", f32 * 4),
        ("num_wheels", u32), ("wow", u32 * 3), ("gear_pos", f32 * 3), ("gear_steer", f32 * 3),
        ("gear_compression", f32 * 3),
        ("cur_time", u32), ("warp", i32), ("visibility", f32),
        ("elevator", f32), ("elevator_trim_tab", f32), ("left_flap", f32), ("right_flap", f32),
        ("left_aileron", f32), ("right_aileron", f32), ("rudder", f32), ("nose_wheel", f32),
        ("speedbrake", f32), ("spoilers", f32),
    ]


class FGNetCtrls(C.BigEndianStructure):
    _fields_ = [
        ("version", u32),
        ("aileron", f64), ("elevator", f64), ("rudder", f64),
        ("aileron_trim", f64), ("elevator_trim", f64), ("rudder_trim", f64),
        ("flaps", f64), ("spoilers", f64), ("speedbrake", f64),
        ("flaps_power", u32), ("flap_motor_ok", u32),
        ("num_engines", u32), ("master_bat", u32 * 4), ("master_alt", u32 * 4),
        ("magnetos", u32 * 4), ("starter_power", u32 * 4),
        ("throttle", f64 * 4), ("mixture", f64 * 4), ("condition", f64 * 4),
        ("fuel_pump_power", u32 * 4), ("prop_advance", f64 * 4),
        ("feed_tank_to", u32 * 4), ("reverse", u32 * 4),
        ("engine_ok", u32 * 4), ("mag_left_ok", u32 * 4), ("mag_right_ok", u32 * 4),
        ("spark_plugs_ok", u32 * 4), ("oil_press_status", u32 * 4), ("fuel_pump_ok", u32 * 4),
        ("num_tanks", u32), ("fuel_selector", u32 * 8), ("xfer_pump", u32 * 5),
        ("cross_feed", u32),
        ("brake_left", f64), ("brake_right", f64), ("copilot_brake_left", f64),
        ("copilot_brake_right", f64), ("brake_parking", f64),
        ("gear_handle", u32), ("master_avionics", u32),
        ("comm_1", f64), ("comm_2", f64), ("nav_1", f64), ("nav_2", f64),
        ("wind_speed_kt", f64), ("wind_dir_deg", f64), ("turbulence_norm", f64),
        ("temp_c", f64), ("press_inhg", f64), ("hground", f64), ("magvar", f64),
        ("icing", u32), ("speedup", u32), ("freeze", u32),
        ("reserved", u32 * 25),
    ]
