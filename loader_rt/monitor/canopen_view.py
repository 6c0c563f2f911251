"""CiA 402 traffic over CANopen as the monitor sees it (:class:`CanOpenChannel`).

``loader-rt monitor --protocol cia402 --profile NAME`` judges a bus of CiA 402 drives
against the message set the profile's ``[cia402]`` section makes
(:class:`loader_rt.cia402.contract.Cia402Contract`): the ``SYNC``, the host's heartbeat
and each drive's ``RPDO1`` every frame ``T``; each drive's ``TPDO1`` and ``TPDO2`` on
every SYNC (``T``); its heartbeat every ``heartbeat_ms``. Each drive's SDO pair, EMCY
and the NMT command are known but not cyclic (periods without a verdict). ``--cycle
NAME=MS`` overrides a period.

Loss, late, jitter and stopped are :class:`~loader_rt.monitor.periods.PeriodTracker`'s.
CANopen PDOs carry no counter or CRC: loss is estimated from the gaps, and the content
checks are the length and the drive's word. Each drive's NMT state (its heartbeat), its
402 state (TPDO1's statusword) and every EMCY code are reported, and every change is an
event. A host that sends SHUTDOWN (or nothing but SHUTDOWN) to every drive as its
streams end has ended them on purpose: its SYNC, heartbeat and RPDOs, and the TPDOs
that follow the SYNC, are then not ``stopped`` (a SHUTDOWN long after a stream fell
silent does not excuse it).
"""

from __future__ import annotations

from typing import Any

from loader_rt.cia402.config import Cia402Axis
from loader_rt.cia402.contract import Cia402Contract
from loader_rt.cia402.objects import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC_COB_ID,
    Command,
    Nmt,
    command_of,
    emcy_text,
    state_of,
)
from loader_rt.codec import FEEL_SENDER, MessageInfo
from loader_rt.messages import Axis, ControlCommand, FeelConfig, LoaderState, Message
from loader_rt.monitor.channel_base import ChannelBase
from loader_rt.monitor.latency import LoopLatency
from loader_rt.monitor.message_stats import MessageStats, new_message_stats
from loader_rt.monitor.periods import PeriodTracker, ended_on_purpose
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import EventLog
from loader_rt.monitor.verdicts import Verdict

__all__ = ["DRIVE_SENDER", "CanOpenChannel", "canopen_messages"]

DRIVE_SENDER = "CiA402"
"""The sender of the drives' messages (the host's are :data:`loader_rt.codec.FEEL_SENDER`)."""


def canopen_messages(contract: Cia402Contract) -> list[tuple[MessageInfo, float | None]]:
    """Every CANopen message of the host and every configured drive, with its expected
    period from the profile (None: not cyclic)."""
    host = {SYNC_COB_ID, HEARTBEAT_BASE + contract.config.host_node_id}
    out = []
    for m in contract.messages():
        host_side = m.frame_id in host or m.message_type is not LoaderState
        out.append((MessageInfo(
            name=m.name, frame_id=m.frame_id, length=m.length, cycle_time_s=m.own_period_s,
            sender=FEEL_SENDER if host_side else DRIVE_SENDER, has_e2e=False, axis=m.axis,
            message_type=m.message_type, data_id=None, streamed_in=None, receivers=()),
            m.own_period_s))
    events: list[tuple[str, int, int, Axis | None, str, type[Message]]] = [
        ("NMT", 0x000, 2, None, FEEL_SENDER, ControlCommand)]
    for ax, d in sorted(contract.config.axes.items()):
        n = d.node_id
        events += [(f"EMCY_node{n}", EMCY_BASE + n, 8, ax, DRIVE_SENDER, LoaderState),
                   (f"SDO_tx_node{n}", SDO_TX_BASE + n, 8, ax, DRIVE_SENDER, LoaderState),
                   (f"SDO_rx_node{n}", SDO_RX_BASE + n, 8, ax, FEEL_SENDER, FeelConfig)]
    for name, frame_id, length, axis, sender, kind in events:
        out.append((MessageInfo(name=name, frame_id=frame_id, length=length, cycle_time_s=None,
                                sender=sender, has_e2e=False, axis=axis, message_type=kind,
                                data_id=None, streamed_in=None, receivers=()), None))
    return out


class _Drive:
    """What one drive last said: NMT state, 402 state, EMCY codes."""

    def __init__(self, cfg: Cia402Axis) -> None:
        self.cfg = cfg
        self.nmt: int | None = None
        self.state: str | None = None
        self.emcy: list[str] = []
        self.commanded_enable = False
        """The host's last RPDO controlword asked for OPERATION ENABLED (or a walk to it)."""

    def report(self) -> dict[str, Any]:
        return {"axis": self.cfg.axis.label,
                "nmt": None if self.nmt is None else _nmt(self.nmt),
                "state": self.state, "emcy": list(self.emcy)}


def _nmt(state: int) -> str:
    try:
        return Nmt(state).name
    except ValueError:
        return str(state)


class CanOpenChannel(ChannelBase):
    """Periods, stops and the drives' word on one channel of CiA 402 traffic.

    Parameters
    ----------
    name
        Channel name as the frames carry it.
    contract
        The profile's CiA 402 message set (nodes, rates, frame period).
    settings
        Tolerances and ``--cycle`` overrides (the E2E settings are not used).
    events
        Where events go (shared by all channels).
    """

    def __init__(self, name: str, contract: Cia402Contract, settings: MonitorSettings,
                 events: EventLog) -> None:
        super().__init__(name, settings, events)
        self.contract = contract
        overrides = dict(settings.cycle_overrides)
        self.messages = {}
        for info, expected in canopen_messages(contract):
            if info.name in overrides:
                source: tuple[float | None, str] = (overrides[info.name], "override")
            else:
                source = (expected, "profile" if expected else "none")
            self.messages[info.frame_id] = new_message_stats(info, name, settings, *source)
        self.drives = {d.node_id: _Drive(d) for d in contract.config.axes.values()}
        self.periods = PeriodTracker(settings, self.events, self._suspended)
        self.latency = LoopLatency(contract, settings.series_points)  # none: no LoaderState
        self.declared = None
        self.host_enabled = False
        self.host_disabled_s: float | None = None
        """When the host's RPDOs last enabled no drive (its streams may end then)."""

    def _judge(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float,
               fd: bool) -> Verdict:
        """A CANopen frame: timed (a boot-up message is an event, not a heartbeat), then
        its length and content."""
        if not (arbitration_id & ~0x7F == HEARTBEAT_BASE and data[:1] == bytes([Nmt.BOOT_UP])):
            self.periods.timing(stats, t, 0)
        if fd or len(data) < stats.info.length:
            stats.rejects["length"] += 1
            self.events.add(t, "length", stats.name,
                            f"{len(data)} bytes{' (CAN FD)' if fd else ''}, expected "
                            f"{stats.info.length} on classic CAN")
            return Verdict("length")
        drive = self.drives.get(arbitration_id & 0x7F)
        base = arbitration_id & ~0x7F
        if drive is not None:
            self._content(drive, base, data, stats, t)
        return Verdict("ok")

    def _content(self, drive: _Drive, base: int, data: bytes, stats: MessageStats,
                 t: float) -> None:
        if base == HEARTBEAT_BASE:
            state = data[0] & 0x7F
            if state != drive.nmt:
                was = "none" if drive.nmt is None else _nmt(drive.nmt)
                self.events.add(t, "nmt_state", stats.name, f"{was} -> {_nmt(state)}")
                drive.nmt = state
        elif base == 0x180:  # TPDO1: the statusword first
            st = state_of(int.from_bytes(data[:2], "little"))
            label = st.label if st else "undefined"
            if label != drive.state:
                self.events.add(t, "drive_state", stats.name,
                                f"{drive.state or 'none'} -> {label}")
                drive.state = label
        elif base == EMCY_BASE:
            text = emcy_text(int.from_bytes(data[:2], "little"))
            drive.emcy.append(text)
            self.events.add(t, "emcy", stats.name, text)
        elif base == 0x200:  # RPDO1: the host's controlword first
            cmd = command_of(int.from_bytes(data[:2], "little"))
            drive.commanded_enable = cmd in (Command.SWITCH_ON, Command.ENABLE_OPERATION)
            self.host_enabled = any(d.commanded_enable for d in self.drives.values())
            if not self.host_enabled:
                self.host_disabled_s = t

    def _suspended(self, stats: MessageStats, since_s: float) -> bool:
        """The host's streams (and the TPDOs its SYNC triggers) end on purpose when its
        last RPDOs enabled no drive, as they fell silent
        (:func:`~loader_rt.monitor.periods.ended_on_purpose`)."""
        drive_heartbeat = stats.info.sender == DRIVE_SENDER and \
            stats.frame_id & ~0x7F == HEARTBEAT_BASE
        return not drive_heartbeat and not self.host_enabled and \
            ended_on_purpose(self.host_disabled_s, since_s, stats, self.settings)

    # ------------------------------------------------------------------ results
    def expected(self) -> list[MessageStats]:
        """The cyclic messages of the host and every configured drive."""
        return [s for _, s in sorted(self.messages.items()) if s.expected_s]

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary of this channel (``protocol``: ``cia402``)."""
        return {**super().report(), "protocol": "cia402",
                "frame_period_ms": round(self.contract.period_s * 1e3, 6),
                "drives": {str(n): d.report() for n, d in sorted(self.drives.items())},
                "declared": None, "loop_latency_ms": self.latency.report(),
                "feel_timing": {}}
