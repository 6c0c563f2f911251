"""The moteus message set of a profile as a wire contract: what the rate plan
(:class:`loader_rt.rates.RatePlan`) and the start-up bus budget read.

Per axis, both CAN FD frames on extended ids with bit-rate switch (``is_fd``, timed by
:func:`loader_rt.fd.fd_frame_time` at ``bus.bitrate`` / ``bus.data_bitrate``):

* ``Moteus<id>_Position`` every frame: mode 10, the seven position registers as
  float32 and the query (:func:`loader_rt.moteus.protocol.position_frame`, 48 bytes;
  32 in the compact layout, ``moteus.resolution = "compact"``);
* ``Moteus<id>_Reply``, the controller's answer to it, once a frame (24 bytes).

A stop (mode 0, 12 bytes) replaces a frame's position command and is not counted
apart.
"""

from __future__ import annotations

from collections.abc import Iterator

from loader_rt.messages import ForceCommand, LoaderState
from loader_rt.moteus.config import MoteusConfig
from loader_rt.moteus.protocol import (
    QUERY,
    QUERY_COMPACT,
    PositionCommand,
    arbitration_id,
    position_frame,
    reply_frame,
)
from loader_rt.rates import DriveContract, DriveMessageInfo


def frame_lengths(compact: bool) -> tuple[int, int]:
    """The command's and the reply's lengths in the layout (float or compact)."""
    zero = PositionCommand(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    query = QUERY_COMPACT if compact else QUERY
    return (len(position_frame(zero, compact=compact)),
            len(reply_frame([(reg, res, 0.0) for reg, res in query])))


class MoteusContract(DriveContract):
    """The frames of every configured controller (a :class:`loader_rt.rates.WireContract`)."""

    config: MoteusConfig

    def _build(self) -> Iterator[DriveMessageInfo]:
        src = self.config.source_id
        command, reply = frame_lengths(self.config.compact)
        for axis, mo in sorted(self.config.axes.items()):
            yield DriveMessageInfo(f"Moteus{mo.id}_Position",
                                    arbitration_id(src, mo.id, prefix=mo.can_prefix),
                                    command, self.period_s, axis, ForceCommand, is_fd=True)
            yield DriveMessageInfo(f"Moteus{mo.id}_Reply",
                                    arbitration_id(mo.id, src, prefix=mo.can_prefix, reply=False),
                                    reply, None, axis, LoaderState, is_fd=True)


__all__ = ["MoteusContract", "frame_lengths"]
