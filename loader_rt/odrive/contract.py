"""The ODrive message set of a profile as a wire contract: what the rate plan
(:class:`loader_rt.rates.RatePlan`) and the start-up bus budget read.

Per axis (names as in ODrive's DBC, ``Axis<node>_<message>``):

* ``Set_Input_Pos`` every frame (the setpoint, and the drive's watchdog feed);
* ``Set_Pos_Gain`` and ``Set_Vel_Gains`` on a change of K or b, at most every
  ``gradient_min_period_s`` (counted at that worst rate);
* from the drive, at its own configured rates: ``Heartbeat``
  (``heartbeat_msg_rate_ms``), ``Get_Encoder_Estimates`` (``encoder_msg_rate_ms``;
  with 0, the reply to an RTR once a frame) and ``Get_Torques``
  (``torque_msg_rate_ms``).

Start-up and event frames (Get_Version, SDO, Set_Controller_Mode, Set_Limits,
Set_Axis_State, Clear_Errors) and the RTR requests themselves (47 bits each, no data)
are not in the budget.
"""

from __future__ import annotations

from collections.abc import Iterator

from loader_rt.messages import (
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)
from loader_rt.odrive.config import OdriveConfig
from loader_rt.odrive.protocol import LAYOUTS, Cmd, arbitration_id
from loader_rt.rates import DriveContract, DriveMessageInfo


class OdriveContract(DriveContract):
    """The messages of every configured drive (a :class:`loader_rt.rates.WireContract`)."""

    config: OdriveConfig

    def _build(self) -> Iterator[DriveMessageInfo]:
        for axis, od in sorted(self.config.axes.items()):
            table, node = LAYOUTS[od.firmware], od.node_id
            rows: list[tuple[Cmd, type[Message], float | None, float | None]] = [
                (Cmd.SET_INPUT_POS, ForceCommand, self.period_s, None),
                (Cmd.SET_POS_GAIN, GradientCommand, None, None),
                (Cmd.SET_VEL_GAINS, GradientCommand, None, None),
                (Cmd.HEARTBEAT, LoaderState, None, od.heartbeat_msg_rate_ms * 1e-3),
                (Cmd.GET_ENCODER_ESTIMATES, LoaderState, None,
                 od.encoder_msg_rate_ms * 1e-3 or None),
            ]
            if od.torque_readback:
                rows.append((Cmd.GET_TORQUES, LoaderState, None, od.torque_msg_rate_ms * 1e-3))
            for cmd, kind, cycle, own in rows:
                lay = table[cmd]
                yield DriveMessageInfo(f"Axis{node}_{lay.name}", arbitration_id(node, cmd),
                                        lay.length, cycle, axis, kind, own_period_s=own)


__all__ = ["OdriveContract"]
