"""ODrive CANSimple traffic as the monitor sees it (:class:`CanSimpleChannel`).

``loader-rt monitor --protocol odrive --profile NAME`` judges a bus of ODrive drives
against the message set the profile's ``[odrive]`` section makes
(:class:`loader_rt.odrive.contract.OdriveContract`). Every CANSimple message of each
configured node's firmware is known (named as in ODrive's DBC, ``Axis<node>_<name>``);
the expected periods, in this order:

1. ``--cycle NAME=MS`` (``override``);
2. the profile (``profile``): ``Set_Input_Pos`` every frame ``T`` (the host's setpoint,
   also what feeds the drive's watchdog); ``Heartbeat``, ``Get_Encoder_Estimates`` and
   ``Get_Torques`` at the drive's configured ``*_msg_rate_ms`` (with
   ``encoder_msg_rate_ms = 0``, the estimates answer an RTR once a frame: ``T``);
3. none: start-up and on-change frames (Set_Pos_Gain, Set_Vel_Gains, Set_Axis_State,
   Get_Version, SDO ...) get periods without a verdict.

Loss, late, jitter and stopped are :class:`~loader_rt.monitor.periods.PeriodTracker`'s,
as for the project DBC. CANSimple has no alive counter and no CRC: loss is estimated from
the gaps, and the only content check is the frame's length against its layout
(``length``). A host that sends ``Set_Axis_State(IDLE)`` to a node has ended its
setpoint stream on purpose (no ``stopped``). Each drive's word (its Heartbeat's
``Axis_State`` and ``Axis_Error``, names per firmware) is reported, and every change
is an event.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from loader_rt.codec import FEEL_SENDER, MessageInfo
from loader_rt.messages import ControlCommand, LoaderState
from loader_rt.monitor.channel_base import ChannelBase
from loader_rt.monitor.latency import LoopLatency
from loader_rt.monitor.message_stats import MessageStats, new_message_stats
from loader_rt.monitor.periods import PeriodTracker, ended_on_purpose
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import EventLog
from loader_rt.monitor.verdicts import Verdict
from loader_rt.odrive import protocol
from loader_rt.odrive.config import OdriveAxis
from loader_rt.odrive.contract import OdriveContract
from loader_rt.odrive.protocol import AxisState, Cmd, Firmware, Layout, split_id

__all__ = ["DRIVE_SENDER", "CanSimpleChannel", "cansimple_messages"]

DRIVE_SENDER = "ODrive"
"""The sender of the drive's messages (the host's are :data:`loader_rt.codec.FEEL_SENDER`)."""


def cansimple_messages(contract: OdriveContract) -> list[tuple[MessageInfo, float | None]]:
    """Every CANSimple message of every configured drive, with its expected period from
    the profile (None: not cyclic)."""
    periodic = {m.frame_id: m.own_period_s or m.cycle_time_s for m in contract.messages()}
    types = {m.frame_id: m.message_type for m in contract.messages()}
    out = []
    for axis, od in sorted(contract.config.axes.items()):
        for lay in protocol.LAYOUTS[od.firmware].values():
            frame_id = protocol.arbitration_id(od.node_id, lay.cmd)
            expected = periodic.get(frame_id)
            if lay.cmd is Cmd.GET_ENCODER_ESTIMATES and od.rtr:
                expected = contract.period_s  # the reply to the RTR the host sends per frame
            out.append((MessageInfo(
                name=f"Axis{od.node_id}_{lay.name}", frame_id=frame_id, length=lay.length,
                cycle_time_s=expected, sender=DRIVE_SENDER if lay.from_drive else FEEL_SENDER,
                has_e2e=False, axis=axis, message_type=types.get(
                    frame_id, LoaderState if lay.from_drive else ControlCommand),
                data_id=None, streamed_in=None, receivers=()), expected))
    return out


class _Drive:
    """What one drive last said in its Heartbeat."""

    def __init__(self, od: OdriveAxis) -> None:
        self.od = od
        self.heartbeats = 0
        self.state: int | None = None
        self.error = 0
        self.errors_seen = 0
        """Every error bit any Heartbeat carried (OR)."""
        self.host_idle_s: deque[float] = deque(maxlen=64)
        """When the host asked this node for IDLE (its setpoints may end then; the
        latest requests)."""

    def report(self) -> dict[str, Any]:
        fw = self.od.firmware
        return {"axis": self.od.axis.label, "firmware": fw.value,
                "heartbeats": self.heartbeats,
                "axis_state": None if self.state is None else _state_name(self.state),
                "axis_error": protocol.error_names(fw, self.error),
                "errors_seen": protocol.error_names(fw, self.errors_seen)}


def _state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return str(state)


class CanSimpleChannel(ChannelBase):
    """Periods, stops and the drives' word on one channel of ODrive traffic.

    Parameters
    ----------
    name
        Channel name as the frames carry it.
    contract
        The profile's ODrive message set (nodes, firmwares, rates, frame period).
    settings
        Tolerances and ``--cycle`` overrides (the E2E settings are not used).
    events
        Where events go (shared by all channels).
    """

    def __init__(self, name: str, contract: OdriveContract, settings: MonitorSettings,
                 events: EventLog) -> None:
        super().__init__(name, settings, events)
        self.contract = contract
        overrides = dict(settings.cycle_overrides)
        self.messages = {}
        for info, expected in cansimple_messages(contract):
            if info.name in overrides:
                source: tuple[float | None, str] = (overrides[info.name], "override")
            else:
                source = (expected, "profile" if expected else "none")
            self.messages[info.frame_id] = new_message_stats(info, name, settings, *source)
        self.drives = {od.node_id: _Drive(od) for od in contract.config.axes.values()}
        self.periods = PeriodTracker(settings, self.events, self._suspended)
        self.latency = LoopLatency(contract, settings.series_points)  # none: no LoaderState
        self.declared = None

    def _judge(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float,
               fd: bool) -> Verdict:
        """A CANSimple frame: timed, then its length and content."""
        self.periods.timing(stats, t, 0)
        node, cmd = split_id(arbitration_id)
        drive = self.drives[node]
        lay = protocol.layout(drive.od.firmware, cmd)
        if lay is None or fd or len(data) < lay.length:
            stats.rejects["length"] += 1
            self.events.add(t, "length", stats.name,
                            f"{len(data)} bytes{' (CAN FD)' if fd else ''}, expected "
                            f"{lay.length if lay else 8} on classic CAN")
            return Verdict("length")
        self._content(drive, lay, protocol.decode(drive.od.firmware, cmd, data), stats, t)
        return Verdict("ok")

    def _content(self, drive: _Drive, lay: Layout, msg: Any, stats: MessageStats,
                 t: float) -> None:
        if lay.cmd is Cmd.HEARTBEAT:
            self._heartbeat(drive, msg, stats, t)
        elif lay.cmd is Cmd.SET_AXIS_STATE and msg.requested_state == AxisState.IDLE:
            drive.host_idle_s.append(t)

    def _heartbeat(self, drive: _Drive, hb: protocol.Heartbeat, stats: MessageStats,
                   t: float) -> None:
        drive.heartbeats += 1
        fw: Firmware = drive.od.firmware
        if hb.axis_state != drive.state:
            was = "none" if drive.state is None else _state_name(drive.state)
            self.events.add(t, "axis_state", stats.name,
                            f"{was} -> {_state_name(hb.axis_state)}")
            drive.state = hb.axis_state
        if hb.axis_error != drive.error:
            self.events.add(t, "axis_error", stats.name,
                            f"{protocol.error_names(fw, drive.error)} -> "
                            f"{protocol.error_names(fw, hb.axis_error)}")
            drive.error = hb.axis_error
            drive.errors_seen |= hb.axis_error

    def _suspended(self, stats: MessageStats, since_s: float) -> bool:
        """A host stream ends on purpose when the host asked its node for IDLE as it
        fell silent (:func:`~loader_rt.monitor.periods.ended_on_purpose`)."""
        if stats.info.sender != FEEL_SENDER:
            return False
        requests = self.drives[split_id(stats.frame_id)[0]].host_idle_s
        return any(ended_on_purpose(t, since_s, stats, self.settings) for t in requests)

    # ------------------------------------------------------------------ results
    def expected(self) -> list[MessageStats]:
        """The cyclic messages of every configured drive (profile rates or ``--cycle``)."""
        return [s for _, s in sorted(self.messages.items()) if s.expected_s]

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary of this channel (``protocol``: ``odrive``)."""
        return {**super().report(), "protocol": "odrive",
                "frame_period_ms": round(self.contract.period_s * 1e3, 6),
                "drives": {str(n): d.report() for n, d in sorted(self.drives.items())},
                "declared": None, "loop_latency_ms": self.latency.report(),
                "feel_timing": {}}
