"""moteus traffic on CAN FD as the monitor sees it (:class:`MoteusChannel`).

``loader-rt monitor --protocol moteus --profile NAME`` judges a bus of moteus
controllers against the message set the profile's ``[moteus]`` section makes
(:class:`loader_rt.moteus.contract.MoteusContract`): per controller, the host's
``Moteus<id>_Position`` (mode 10 with its query; a stop, mode 0, in its place) and the
controller's ``Moteus<id>_Reply`` every frame ``T``, on 29-bit ids as CAN FD frames.
``--cycle NAME=MS`` overrides a period.

Loss, late, jitter and stopped are :class:`~loader_rt.monitor.periods.PeriodTracker`'s.
The register protocol carries no counter or CRC of its own (the FD CRC is the bus's):
loss is estimated from the gaps, and the content checks are that the frame is CAN FD
and parses as register subframes (rejections ``classic_on_fd`` and ``not_subframes``,
counted with the contract failures: ``--fail-on e2e``). Each controller's word
(its reply's mode and fault code) is reported, and every change is an event. A host
whose last command to a controller was a stop, as the streams fell silent, has ended
them on purpose: its commands, and the replies they ask for, are then not ``stopped``.
"""

from __future__ import annotations

from typing import Any

from loader_rt.codec import FEEL_SENDER, MessageInfo
from loader_rt.messages import LoaderState
from loader_rt.monitor.channel_base import ChannelBase
from loader_rt.monitor.latency import LoopLatency
from loader_rt.monitor.message_stats import MessageStats, new_message_stats
from loader_rt.monitor.periods import PeriodTracker, ended_on_purpose
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import EventLog
from loader_rt.monitor.verdicts import CLASSIC_ON_FD, NOT_SUBFRAMES, REJECT_TEXT, Verdict
from loader_rt.moteus import protocol as p
from loader_rt.moteus.config import MoteusAxis
from loader_rt.moteus.contract import MoteusContract

__all__ = ["DRIVE_SENDER", "MoteusChannel", "moteus_messages"]

DRIVE_SENDER = "moteus"
"""The sender of the controllers' replies (the host's are :data:`loader_rt.codec.FEEL_SENDER`)."""


def moteus_messages(contract: MoteusContract) -> list[tuple[MessageInfo, float | None]]:
    """Every controller's command and reply, each expected once a frame ``T`` (the host
    queries in every command)."""
    out: list[tuple[MessageInfo, float | None]] = []
    for m in contract.messages():
        drive = m.message_type is LoaderState
        out.append((MessageInfo(
            name=m.name, frame_id=m.frame_id, length=m.length, cycle_time_s=contract.period_s,
            sender=DRIVE_SENDER if drive else FEEL_SENDER, has_e2e=False, axis=m.axis,
            message_type=m.message_type, data_id=None, streamed_in=None, receivers=()),
            contract.period_s))
    return out


def _mode(mode: int) -> str:
    try:
        return f"{mode} {p.Mode(mode).name.lower().replace('_', ' ')}"
    except ValueError:
        return str(mode)


class _Controller:
    """What one controller last said, and what the host last asked of it."""

    def __init__(self, mo: MoteusAxis) -> None:
        self.mo = mo
        self.mode: int | None = None
        self.fault = 0
        self.faults: list[str] = []
        self.stopped_s: float | None = None
        """When the host's last command to it was a stop (mode 0); None while it commands."""

    def report(self) -> dict[str, Any]:
        return {"axis": self.mo.axis.label, "mode": None if self.mode is None else _mode(self.mode),
                "fault": p.fault_name(self.fault) if self.fault else None,
                "faults": list(self.faults)}


class MoteusChannel(ChannelBase):
    """Periods, stops and the controllers' word on one channel of moteus traffic.

    Parameters
    ----------
    name
        Channel name as the frames carry it.
    contract
        The profile's moteus message set (ids, frame period).
    settings
        Tolerances and ``--cycle`` overrides (the E2E settings are not used).
    events
        Where events go (shared by all channels).
    """

    extended_ids = True

    def __init__(self, name: str, contract: MoteusContract, settings: MonitorSettings,
                 events: EventLog) -> None:
        super().__init__(name, settings, events)
        self.contract = contract
        overrides = dict(settings.cycle_overrides)
        self.messages = {}
        self.units: dict[int, _Controller] = {}
        for info, expected in moteus_messages(contract):
            if info.name in overrides:
                source: tuple[float | None, str] = (overrides[info.name], "override")
            else:
                source = (expected, "profile")
            self.messages[info.frame_id] = new_message_stats(info, name, settings, *source)
        for mo in contract.config.axes.values():
            unit = _Controller(mo)
            for m in contract.messages():
                if m.axis is mo.axis:
                    self.units[m.frame_id] = unit
        self.periods = PeriodTracker(settings, self.events, self._suspended)
        self.latency = LoopLatency(contract, settings.series_points)  # none: no DBC states
        self.declared = None

    def _judge(self, stats: MessageStats, arbitration_id: int, data: bytes, t: float,
               fd: bool) -> Verdict:
        """A moteus frame: CAN FD and its subframes checked, then timed (a rejected frame
        is no period sample: it would hide a lost one), then what it says."""
        if not fd:
            return self._reject(stats, CLASSIC_ON_FD, t, f"{len(data)} bytes on classic CAN")
        try:
            parsed = p.parse(data)
            status = p.status(parsed) if stats.info.sender == DRIVE_SENDER else None
        except ValueError as err:
            return self._reject(stats, NOT_SUBFRAMES, t, str(err))
        self.periods.timing(stats, t, 0)
        unit = self.units[arbitration_id]
        if status is not None:
            self._reply(unit, status, stats, t)
        else:
            mode = parsed.writes.get(p.Reg.MODE)
            if mode is not None:
                unit.stopped_s = t if int(mode) == p.Mode.STOPPED else None
        return Verdict("ok")

    def _reject(self, stats: MessageStats, kind: str, t: float, detail: str) -> Verdict:
        stats.rejects[kind] += 1
        self.events.add(t, kind, stats.name, f"{REJECT_TEXT[kind]}: {detail}")
        return Verdict(kind)

    def _reply(self, unit: _Controller, st: p.Status, stats: MessageStats, t: float) -> None:
        if st.mode != unit.mode:
            was = "none" if unit.mode is None else _mode(unit.mode)
            fault = f" ({p.fault_name(st.fault)})" if st.fault else ""
            self.events.add(t, "drive_mode", stats.name, f"{was} -> {_mode(st.mode)}{fault}")
            unit.mode = st.mode
        if st.fault and st.fault != unit.fault:
            unit.faults.append(p.fault_name(st.fault))
            self.events.add(t, "fault", stats.name, p.fault_name(st.fault))
        unit.fault = st.fault

    def _suspended(self, stats: MessageStats, since_s: float) -> bool:
        """The host's commands (and the replies they ask for) end on purpose when its
        last command to this controller was a stop, as the silence began."""
        unit = self.units[stats.frame_id]
        return ended_on_purpose(unit.stopped_s, since_s, stats, self.settings)

    # ------------------------------------------------------------------ results
    def expected(self) -> list[MessageStats]:
        """Every controller's command and reply."""
        return [s for _, s in sorted(self.messages.items()) if s.expected_s]

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary of this channel (``protocol``: ``moteus``)."""
        controllers = {str(u.mo.id): u.report() for u in
                       sorted(set(self.units.values()), key=lambda u: u.mo.id)}
        return {**super().report(), "protocol": "moteus",
                "frame_period_ms": round(self.contract.period_s * 1e3, 6),
                "controllers": controllers, "declared": None,
                "loop_latency_ms": self.latency.report(), "feel_timing": {}}
