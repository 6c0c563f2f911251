"""What the feel computer says of its own streams, and the expected period it sets.

The expected period of a message (what late, missed and stopped are judged
against) comes from, in this order: ``--cycle`` (``override``), the frame period
the feel computer declares in ``FeelConfig`` for its own messages (``declared``;
``pending`` until the first one, at most ``declaration_grace_s``), the DBC's cycle
time (``dbc``), else none (:func:`initial_expectation`).

:class:`FeelDeclarations` keeps the declaration (a changed rate only once two
frames in a row say it), the command mode of each axis, the axes disengaged and
a clean-shutdown announcement: together they say which streams the sender ended
on purpose (:meth:`~FeelDeclarations.suspended`) and which messages a channel
should carry (:meth:`~FeelDeclarations.expected`).
"""

from __future__ import annotations

from collections.abc import Callable

from loader_rt.codec import FEEL_SENDER, Contract, MessageInfo
from loader_rt.messages import CommandMode, ControlCommand, ControlRequest, FeelConfig, Message
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.periods import ended_on_purpose
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import ChannelEvents

__all__ = ["FeelDeclarations", "initial_expectation"]

Replay = Callable[[MessageStats], None]
"""Judges the periods a message kept while its expected period was pending."""


def initial_expectation(info: MessageInfo, contract: Contract,
                        settings: MonitorSettings) -> tuple[float | None, str]:
    """``(expected period in s or None, source)`` of a message before any frame."""
    overrides = dict(settings.cycle_overrides)
    if info.name in overrides:
        return overrides[info.name], "override"
    if contract.follows_declaration(info.frame_id) and settings.use_declared:
        return None, "pending"
    if info.cycle_time_s:
        return info.cycle_time_s, "dbc"
    return None, "none"


class FeelDeclarations:
    """The feel computer's word on one channel: declared rates, modes, engagement.

    Parameters
    ----------
    contract
        The DBC contract (which messages follow the declared rate, and at what period).
    settings
        Whether declarations are used, and the grace time before falling back to the DBC.
    messages
        The channel's message records, by frame id (their expected periods are set here).
    events
        Where this channel's events go.
    """

    def __init__(self, contract: Contract, settings: MonitorSettings,
                 messages: dict[int, MessageStats], events: ChannelEvents) -> None:
        self.contract = contract
        self.settings = settings
        self.messages = messages
        self.events = events
        self.declared: FeelConfig | None = None
        self.declared_at_s: float | None = None
        self._candidate: FeelConfig | None = None
        """A changed declaration seen once, waiting for a second frame to confirm it."""
        self._axis_mode: dict[str, CommandMode] = {}
        self._disengaged: dict[str, float] = {}
        """Axis -> when the feel computer disengaged it (its streams may end then)."""
        self._shutdown_s: float | None = None
        """When the feel computer last announced a clean shutdown (FeelConfig Stopped)."""

    # ------------------------------------------------------------------ content
    def observe(self, stats: MessageStats, msg: Message | None, t: float,
                replay: Replay) -> None:
        """Take what a usable frame of ``stats`` at ``t`` says (FeelConfig,
        ControlCommand; others say nothing here); ``replay`` judges what waited for the
        declared rate."""
        if isinstance(msg, FeelConfig):
            # the rate is the sender's word: never from a frame that failed E2E or a
            # second sender's (same counter, other content: neither reaches here), and a
            # change of it only once two frames in a row say it (a forged frame with a
            # guessed counter cannot change the periods every verdict is judged by)
            self._consider(msg, t, replay)
            if msg.stopped:  # the shutdown announcement: the silence after it is meant
                self._shutdown_s = t
                self.events.add(t, "shutdown", stats.name,
                                "the feel computer announced a clean shutdown")
        elif isinstance(msg, ControlCommand):
            axis = msg.axis.label
            self._axis_mode[axis] = msg.mode
            if msg.request is ControlRequest.DISENGAGE:
                self._disengaged[axis] = t
            elif msg.request is ControlRequest.ENGAGE:
                self._disengaged.pop(axis, None)

    def commanded(self, axis: str) -> None:
        """A command frame of ``axis`` arrived: the axis is streamed again."""
        self._disengaged.pop(axis, None)

    def _consider(self, cfg: FeelConfig, t: float, replay: Replay) -> None:
        old = self.declared
        if old is None or _same_rates(cfg, old) or (
                self._candidate is not None and _same_rates(cfg, self._candidate)):
            self._candidate = None
            self._declare(cfg, t, replay)
            return
        self._candidate = cfg
        self.events.add(t, "declaration", "FeelConfig",
                        f"frame period {cfg.frame_period_s * 1e3:g} ms declared (was "
                        f"{old.frame_period_s * 1e3:g} ms): taken once confirmed")

    def _declare(self, cfg: FeelConfig, t: float, replay: Replay) -> None:
        old = self.declared
        if old is None or (cfg.frame_period_s, cfg.state_period_s) != \
                (old.frame_period_s, old.state_period_s):
            for stats in self.messages.values():
                if stats.source in ("pending", "declared", "dbc") and \
                        self.contract.follows_declaration(stats.frame_id) and \
                        self.settings.use_declared:
                    stats.expected_s = self.contract.expected_period_s(stats.frame_id, cfg)
                    if stats.source == "pending":
                        stats.source = "declared"
                        replay(stats)
                    stats.source = "declared"
        self.declared = cfg
        self.declared_at_s = t

    # ------------------------------------------------------------------ fall-back
    def resolve_pending(self, t: float, first_s: float, replay: Replay) -> None:
        """Without a FeelConfig within the grace time (from the channel's first frame
        at ``first_s``), fall back to the DBC cycle times."""
        if self.declared is None and t - first_s >= self.settings.declaration_grace_s:
            self.fall_back(replay)

    def fall_back(self, replay: Replay) -> None:
        """Judge every message still waiting for a declaration against its DBC cycle."""
        for stats in self.messages.values():
            if stats.source == "pending":
                stats.expected_s, stats.source = stats.info.cycle_time_s, "dbc"
                replay(stats)

    # ------------------------------------------------------------------ judgements
    def suspended(self, stats: MessageStats, since: float) -> bool:
        """True if the sender ended this stream on purpose: the feel computer announced
        its clean shutdown (every one of its messages), or disengaged the axis, as the
        silence began at ``since`` (:func:`~loader_rt.monitor.periods.ended_on_purpose`),
        or streams the other mode."""
        info = stats.info
        if info.sender != FEEL_SENDER:
            return False
        if ended_on_purpose(self._shutdown_s, since, stats, self.settings):
            return True
        if info.axis is None:
            return False
        axis = info.axis.label
        if ended_on_purpose(self._disengaged.get(axis), since, stats, self.settings):
            return True
        mode = self._axis_mode.get(axis) or (self.declared.mode if self.declared else None)
        return info.streamed_in is not None and mode is not None and info.streamed_in is not mode

    def expected(self, seen: list[MessageStats]) -> list[MessageStats]:
        """The cyclic DBC messages the channel should carry (``seen``: those that appeared).

        With a FeelConfig: the messages of the declared axes and of the command
        mode streamed (StreamedInMode), plus the axis-less ones. Without: the
        axes and modes seen in any frame (every mode if no mode-specific frame
        was seen); every cyclic message if no DBC message was seen at all.
        """
        cyclic = [s for _, s in sorted(self.messages.items()) if s.info.cycle_time_s]
        if not seen and self.declared is None:
            return cyclic
        if self.declared is not None:
            axes = {a.label for a in self.declared.axes}
            modes = {self.declared.mode, *self._axis_mode.values()}
        else:
            axes = {s.info.axis.label for s in seen if s.info.axis is not None}
            modes = {s.info.streamed_in for s in seen if s.info.streamed_in is not None}
            modes |= set(self._axis_mode.values())
            if not modes:
                modes = set(CommandMode)
        return [s for s in cyclic
                if (s.info.axis is None or s.info.axis.label in axes)
                and (s.info.streamed_in is None or s.info.streamed_in in modes)]


def _same_rates(a: FeelConfig, b: FeelConfig) -> bool:
    return (a.frame_period_s, a.state_period_s, a.mode, a.pitch, a.roll, a.yaw) == (
        b.frame_period_s, b.state_period_s, b.mode, b.pitch, b.roll, b.yaw)
