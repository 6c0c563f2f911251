"""The project DBC's side of the virtual loader: its frames in and out, in one place.

:class:`DbcPort` drains the bus (``recv(timeout=0)``, no threads), decodes every
frame with the loader's :class:`~loader_rt.codec.Codec` (its own E2E receivers),
counts and classifies what it rejects, and hands the loader a list of verdicts per
axis (a decoded command, an E2E failure, a second sender); it encodes and sends the
``LoaderState`` of an axis. The loader's sample path (:mod:`loader_rt.plant.node`)
knows nothing of the DBC beyond this class, so the same axes and supervisors can sit
behind another protocol.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

from loader_rt.bus import make_frame
from loader_rt.codec import E2E_FAILURE_KINDS, Codec
from loader_rt.config import LoaderConfig
from loader_rt.e2e import P01Config
from loader_rt.errors import BusClosedError, BusError
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ForceCommand,
    GradientCommand,
    LoaderState,
)
from loader_rt.plant.supervisor import Command

__all__ = ["E2E_KINDS", "RX_ERROR_KINDS", "DbcPort", "Verdict", "loader_e2e"]

E2E_KINDS = E2E_FAILURE_KINDS
"""Frame-error kinds that count as E2E failures for the watchdog."""

RX_ERROR_KINDS = ("foreign", "syncing", "error_frame", "remote_frame")
"""Keys of :attr:`DbcPort.rx_errors` besides the codec's ``REJECT_KINDS`` (the metrics
export each from zero)."""

COMMAND_KINDS = (ForceCommand, GradientCommand, CentreCommand, ControlCommand)

Verdict = tuple[Axis, Command | str | None]
"""What one received frame means for an axis: a command, ``None`` (an E2E failure),
``"foreign"`` (a frame on the axis's own state id) or ``"conflict"`` (a command id
with the same alive counter and other content: two senders)."""

StateValues = tuple[float, float, float, bool, CommandMode, bool, bool]
"""``LoaderState``'s position, velocity, force, engaged, mode, fault, watchdog latched."""


def loader_e2e(loader: LoaderConfig) -> P01Config:
    """The loader's E2E P01 receivers.

    The loader has no receive cycle of its own (commands come at the feel
    computer's rate), so it never calls ``no_new_data``; the first frame of a
    sequence acts at once (its content still passes the plausibility rules); up to
    ``e2e_failure_limit - 1`` lost or corrupt frames in a row are tolerated (the
    watchdog's own limit), a larger counter jump re-synchronises and the frame after
    it is not applied.
    """
    return P01Config(max_delta_counter_init=max(1, min(14, loader.e2e_failure_limit)),
                     max_no_new_or_repeated_data=14, sync_counter_init=1, trust_initial=True)


class DbcPort:
    """The loader's frames on ``bus`` for the loaded ``axes``, by the project DBC.

    ``rx_ready`` is the bus's own test for a pending frame where it has one (the
    in-process bus): the loader's fast path needs it; without it every sample polls.
    """

    def __init__(self, bus: Any, codec: Codec, axes: Iterable[Axis]) -> None:
        self.bus = bus
        self.codec = codec
        self.axes = frozenset(axes)
        self.tx_ids = {ax: codec.frame_id(LoaderState, ax) for ax in self.axes}
        # ids only this loader transmits: a frame received on one is a second sender
        self._own_ids = {i: ax for ax, i in self.tx_ids.items()}
        self._rx_axis = {codec.frame_id(kind, ax): ax for ax in Axis for kind in COMMAND_KINDS}
        self.rx_errors: Counter[str] = Counter()
        """Rejected frames by kind (``crc``, ``counter``, ``length``, ``range``, ``unknown_id``)."""
        self.rx_frames = 0
        self.rx_commands = 0
        self.tx_frames = 0
        self.foreign_frames = 0
        ready = getattr(bus, "rx_ready", None)
        self.rx_ready: Callable[[], bool] | None = ready if callable(ready) else None
        send_data = getattr(bus, "send_data", None)
        self._send_data: Callable[[int, bytes, float], None] | None = (
            send_data if callable(send_data) else None)

    def receive(self, verdicts: list[Verdict]) -> None:
        """Drain the bus; append the verdict of every frame for a loaded axis."""
        ready = self.rx_ready
        if ready is not None and not ready():
            return  # the in-process bus says it has nothing: no empty recv
        recv = self.bus.recv
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_remote_frame:
                self.rx_errors["error_frame" if frame.is_error_frame else "remote_frame"] += 1
                continue
            self._frame(frame.arbitration_id, bytes(frame.data), frame.is_extended_id,
                        verdicts)

    def _frame(self, arb_id: int, data: bytes, extended: bool, verdicts: list[Verdict]) -> None:
        self.rx_frames += 1
        if not extended and arb_id in self._own_ids:
            self.foreign_frames += 1
            self.rx_errors["foreign"] += 1
            verdicts.append((self._own_ids[arb_id], "foreign"))
            return
        rec = self.codec.receive(arb_id, data, is_extended_id=extended)
        if rec.kind is not None:
            self.rx_errors[rec.kind] += 1
            ax = self._rx_axis.get(arb_id)
            if ax is not None and ax in self.axes:
                if rec.kind == "conflict":  # same counter, other content: two senders
                    self.foreign_frames += 1
                    verdicts.append((ax, "conflict"))
                elif rec.kind in E2E_KINDS:
                    verdicts.append((ax, None))
            return
        msg = rec.message
        if not rec.usable:
            self.rx_errors["syncing"] += 1
            return
        if isinstance(msg, COMMAND_KINDS) and msg.axis in self.axes:
            # (state frames of another loader, FeelTiming: not for us)
            self.rx_commands += 1
            verdicts.append((msg.axis, msg))

    def where(self, axis: Axis, verdict: str) -> str:
        """Where a second sender of ``verdict`` (``foreign``, ``conflict``) spoke."""
        if verdict == "foreign":
            return self.codec.message_name(self.tx_ids[axis])
        return "a command id (same alive counter, other content)"

    def send_state(self, axis: Axis, values: StateValues, now_s: float) -> None:
        """Encode (sensor quantisation: the DBC resolution) and send ``LoaderState``."""
        arb_id, data = self.codec.encode_values(LoaderState, axis, values, clip=True)
        try:
            if self._send_data is not None:  # the in-process bus: no intermediate message
                self._send_data(arb_id, data, now_s)
            else:
                self.bus.send(make_frame(arb_id, data, timestamp=now_s))
        except BusClosedError:  # the transport is gone: the run ends (exit 3), as is
            raise
        except Exception as err:  # python-can backends raise their own error types
            raise BusError(f"virtual loader cannot send {self.codec.message_name(arb_id)}: "
                           f"{err}") from err
        self.tx_frames += 1
