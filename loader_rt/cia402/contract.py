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

from loader_rt.cia402.config import Cia402Config
from loader_rt.cia402.objects import HEARTBEAT_BASE, RPDO_BASE, SYNC_COB_ID, TPDO_BASE
from loader_rt.messages import (
    FeelConfig,
    FeelTiming,
    ForceCommand,
    LoaderState,
)
from loader_rt.rates import DriveContract, DriveMessageInfo


class Cia402Contract(DriveContract):
    """The messages of the host and every configured drive (a
    :class:`loader_rt.rates.WireContract`)."""

    config: Cia402Config

    def _build(self) -> Iterator[DriveMessageInfo]:
        t = self.period_s
        yield DriveMessageInfo("SYNC", SYNC_COB_ID, 0, t, None, FeelTiming, own_period_s=t)
        host = self.config.host_node_id
        yield DriveMessageInfo(f"Heartbeat_host{host}", HEARTBEAT_BASE + host, 1, t, None,
                                FeelConfig, own_period_s=t)
        for axis, d in sorted(self.config.axes.items()):
            n = d.node_id
            yield DriveMessageInfo(f"RPDO1_node{n}", RPDO_BASE[0] + n, 4, t, axis,
                                    ForceCommand, own_period_s=t)
            yield DriveMessageInfo(f"TPDO1_node{n}", TPDO_BASE[0] + n, 6, None, axis,
                                    LoaderState, own_period_s=t)
            yield DriveMessageInfo(f"TPDO2_node{n}", TPDO_BASE[1] + n, 6, None, axis,
                                    LoaderState, own_period_s=t)
            yield DriveMessageInfo(f"Heartbeat_node{n}", HEARTBEAT_BASE + n, 1, None, axis,
                                    LoaderState, own_period_s=d.heartbeat_ms * 1e-3)


__all__ = ["Cia402Contract"]
