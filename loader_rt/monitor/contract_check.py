"""The E2E and contract verdict on each frame of one channel (:class:`ContractCheck`).

Every data frame on a DBC id goes through :meth:`loader_rt.codec.Codec.receive`
of the channel's own :class:`~loader_rt.codec.Codec` (the per-node E2E channel
state over the shared :class:`~loader_rt.codec.Contract`), so the monitor's E2E
verdict on a frame is the daemon's and the virtual loader's verdict: one checker.
A CAN FD frame on a classic message never reaches it (:data:`FD_ON_CLASSIC`).
"""

from __future__ import annotations

from loader_rt.codec import Codec, Contract, Reception
from loader_rt.e2e import P01Config, P01Status
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.stats import ChannelEvents
from loader_rt.monitor.verdicts import FD_ON_CLASSIC, REJECT_TEXT, Verdict

__all__ = ["ContractCheck"]


class ContractCheck:
    """One channel's E2E receivers, and the rejections and statuses per message.

    Parameters
    ----------
    contract
        The DBC contract (shared by all channels).
    e2e
        The E2E P01 receiver parameters.
    events
        Where this channel's events go.
    """

    def __init__(self, contract: Contract, e2e: P01Config, events: ChannelEvents) -> None:
        self.codec = Codec(contract=contract, e2e=e2e)
        self.events = events

    @staticmethod
    def fd_on_classic(stats: MessageStats, fd: bool) -> bool:
        """True for a CAN FD frame on a message the DBC defines as classic CAN."""
        return fd and not getattr(stats.info, "is_fd", False)

    def reject_fd(self, stats: MessageStats, t: float) -> Verdict:
        """The verdict on a CAN FD frame on a classic message: a classic controller sees
        a form error, the frame never reaches the E2E receiver (and "wrong length"
        would mislead)."""
        stats.rejects[FD_ON_CLASSIC] += 1
        self.events.add(t, FD_ON_CLASSIC, stats.name, REJECT_TEXT[FD_ON_CLASSIC])
        return Verdict(FD_ON_CLASSIC)

    def receive(self, stats: MessageStats, arbitration_id: int, data: bytes,
                extended: bool) -> Reception:
        """The codec's verdict on a data frame of ``stats`` (its P01 status counted)."""
        rec = self.codec.receive(arbitration_id, data, is_extended_id=extended)
        if rec.status is not None:
            stats.statuses[rec.status.value] += 1
        return rec

    def reject(self, stats: MessageStats, arbitration_id: int, kind: str,
               status: P01Status | None, t: float) -> Verdict:
        """Account a frame the codec rejected as ``kind`` (with P01 ``status``) at ``t``."""
        if status is None and stats.has_counter:
            # a frame the P01 check never saw (wrong length): a receive cycle without
            # new data for this id, as the daemon's frame loop counts it
            self.codec.no_new_data(arbitration_id)
        stats.rejects[kind] += 1
        self.events.add(t, kind, stats.name, REJECT_TEXT.get(kind, kind))
        return Verdict(kind, status)
