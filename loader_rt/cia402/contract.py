"""The CANopen message set of a CiA 402 profile as a wire contract: what the rate plan
(:class:`loader_rt.rates.RatePlan`) and the start-up bus budget read.

Every frame the host sends, per axis, ``RPDO1`` (controlword + target torque, 4 bytes),
then once for the bus the ``SYNC`` (no data) and its own heartbeat (``0x700 +
host_node_id``, 1 byte). On that SYNC every drive sends ``TPDO1`` (statusword +
position actual, 6 bytes) and ``TPDO2`` (velocity actual + torque actual, 6 bytes);
and its heartbeat every ``heartbeat_ms``. SDO (start-up, re-arm), NMT and EMCY frames
are events, not in the budget.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from loader_rt.cia402.config import Cia402Config
from loader_rt.cia402.objects import HEARTBEAT_BASE, RPDO_BASE, SYNC_COB_ID, TPDO_BASE
from loader_rt.messages import (
    Axis,
    CommandMode,
    FeelConfig,
    FeelTiming,
    ForceCommand,
    LoaderState,
    Message,
)


@dataclass(frozen=True, slots=True)
class Cia402MessageInfo:
    """One CANopen message, as the rate plan reads it."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    axis: Axis | None
    message_type: type[Message]
    streamed_in: CommandMode | None = None
    own_period_s: float | None = None


class Cia402Contract:
    """The messages of the host and every configured drive (a
    :class:`loader_rt.rates.WireContract`)."""

    def __init__(self, config: Cia402Config, period_s: float) -> None:
        self.config = config
        self.period_s = period_s
        self._infos = tuple(self._build())

    def _build(self) -> Iterator[Cia402MessageInfo]:
        t = self.period_s
        yield Cia402MessageInfo("SYNC", SYNC_COB_ID, 0, t, None, FeelTiming, own_period_s=t)
        host = self.config.host_node_id
        yield Cia402MessageInfo(f"Heartbeat_host{host}", HEARTBEAT_BASE + host, 1, t, None,
                                FeelConfig, own_period_s=t)
        for axis, d in sorted(self.config.axes.items()):
            n = d.node_id
            yield Cia402MessageInfo(f"RPDO1_node{n}", RPDO_BASE[0] + n, 4, t, axis,
                                    ForceCommand, own_period_s=t)
            yield Cia402MessageInfo(f"TPDO1_node{n}", TPDO_BASE[0] + n, 6, None, axis,
                                    LoaderState, own_period_s=t)
            yield Cia402MessageInfo(f"TPDO2_node{n}", TPDO_BASE[1] + n, 6, None, axis,
                                    LoaderState, own_period_s=t)
            yield Cia402MessageInfo(f"Heartbeat_node{n}", HEARTBEAT_BASE + n, 1, None, axis,
                                    LoaderState, own_period_s=d.heartbeat_ms * 1e-3)

    def messages(self) -> tuple[Cia402MessageInfo, ...]:
        return self._infos


__all__ = ["Cia402Contract", "Cia402MessageInfo"]
