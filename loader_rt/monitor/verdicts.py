"""What the monitor says of one frame (:class:`Verdict`) and the names and texts of
the contract's rejections.

A frame's E2E and contract verdict is the codec's own
(:meth:`loader_rt.codec.Codec.receive`, see :mod:`loader_rt.monitor.contract_check`);
the monitor adds one kind of its own, :data:`FD_ON_CLASSIC`, for a CAN FD frame on
a DBC message that is classic CAN (a classic controller sees a form error).
"""

from __future__ import annotations

from dataclasses import dataclass

from loader_rt.codec import E2E_FAILURE_KINDS, REJECT_KINDS
from loader_rt.e2e import P01Status
from loader_rt.messages import Message

__all__ = ["CLASSIC_ON_FD", "CONTRACT_FAILURES", "FD_ON_CLASSIC", "NOT_SUBFRAMES", "REJECT_TEXT",
           "REPORTED_REJECTS", "Verdict"]


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the monitor made of one frame (returned by
    :meth:`loader_rt.monitor.channel.ChannelAnalyzer.feed`)."""

    kind: str
    """``"ok"`` (usable data), ``"syncing"`` (valid, the P01 receiver is not yet
    in sequence), a :data:`loader_rt.codec.REJECT_KINDS` key, or for frames that
    are not judged: ``"unknown_id"``, ``"remote"``, ``"error_frame"``, ``"filtered"``."""
    status: P01Status | None = None
    message: Message | None = None


FD_ON_CLASSIC = "fd_on_classic"
"""Verdict on a CAN FD frame carrying a DBC id whose message is classic CAN."""

CLASSIC_ON_FD = "classic_on_fd"
"""Verdict on a classic CAN frame carrying the id of a CAN FD message (moteus)."""

NOT_SUBFRAMES = "not_subframes"
"""Verdict on a moteus frame whose data does not parse as register subframes."""

CONTRACT_FAILURES = E2E_FAILURE_KINDS | {FD_ON_CLASSIC, CLASSIC_ON_FD, NOT_SUBFRAMES}
"""The rejections a message's ``e2e_errors`` count."""

REPORTED_REJECTS = (*REJECT_KINDS, FD_ON_CLASSIC, CLASSIC_ON_FD, NOT_SUBFRAMES)
"""The rejection kinds a report lists (in this order)."""

REJECT_TEXT = {
    FD_ON_CLASSIC: "a CAN FD frame on a classic CAN message of the DBC",
    CLASSIC_ON_FD: "a classic CAN frame on a CAN FD message",
    NOT_SUBFRAMES: "data that are not register subframes",
    "length": "wrong data length for the DBC message",
    "crc": "E2E CRC does not match",
    "counter": "alive counter 15 is invalid",
    "range": "a raw value outside its signal's range",
    "repeated": "alive counter repeated, same content (not new data)",
    "sequence": "alive counter outside the accepted window (P01 WRONGSEQUENCE)",
    "conflict": "alive counter repeated with other content (two senders?)",
}
"""The event text of each rejection kind."""
