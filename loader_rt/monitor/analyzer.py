"""The frame-timing analyzer: frames in (with their bus timestamps), verdicts out.

Feed it every frame seen on the bus, in timestamp order, from a live bus, a
log file or in-process::

    analyzer = Analyzer(Contract())
    analyzer.feed(arbitration_id, data, timestamp_s)
    analyzer.finish()                   # end of the log: raises the open timeouts
    report = analyzer.report()          # the JSON-shaped dict

Frames are analysed per bus channel (:class:`~loader_rt.monitor.channel.ChannelAnalyzer`):
each channel has its own E2E receivers, timing, bus load and loop latency, so
a log of several buses (or one bus copied onto two channels) is never merged.
Extended ids never match the DBC's 11-bit ids and are listed apart.

Expected period of a message (what late, missed and stopped are judged against):

1. ``--cycle NAME=MS`` (:attr:`MonitorSettings.cycle_overrides`), for foreign senders;
2. for the feel computer's messages, the frame period it declares in
   ``FeelConfig`` (on start, then every second): a message of DBC cycle ``c``
   is sent every ``max(1, round(c / T))`` frames
   (:func:`loader_rt.config.frames_every`). Until the first FeelConfig (at
   most :attr:`MonitorSettings.declaration_grace_s`) its periods are kept and
   judged when the rate is known;
3. the DBC's GenMsgCycleTime (the contract's fastest rate);
4. none: periods are reported without a late/missed/stopped verdict.

:mod:`loader_rt.monitor.declarations` sets it; :mod:`loader_rt.monitor.periods`
defines lost, missed (estimated), late and stopped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

from loader_rt.cia402.contract import Cia402Contract
from loader_rt.codec import Codec, Contract
from loader_rt.errors import ConfigError
from loader_rt.monitor.canopen_view import CanOpenChannel
from loader_rt.monitor.cansimple import CanSimpleChannel
from loader_rt.monitor.channel import ChannelAnalyzer
from loader_rt.monitor.channel_base import ChannelBase
from loader_rt.monitor.message_stats import MessageStats
from loader_rt.monitor.moteus_view import MoteusChannel
from loader_rt.monitor.settings import MonitorSettings
from loader_rt.monitor.stats import DurationStats, EventLog
from loader_rt.monitor.verdicts import Verdict
from loader_rt.moteus.contract import MoteusContract
from loader_rt.odrive.contract import OdriveContract

__all__ = [
    "GATES",
    "Analyzer",
    "Frame",
    "MessageStats",
    "MonitorSettings",
    "Verdict",
]

GATES = ("late", "missed", "e2e", "stopped", "absent", "errors", "truncated")
"""Conditions ``--fail-on`` can gate on."""


class Frame(NamedTuple):
    """A frame as the monitor sees it (what python-can's ``Message`` carries)."""

    arbitration_id: int
    data: bytes
    timestamp_s: float
    is_extended_id: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    is_remote: bool = False
    is_error: bool = False
    channel: str = ""
    """Bus channel the frame was seen on (``""`` if the source names none)."""
    dlc: int | None = None
    """The DLC field (differs from ``len(data)`` only for a remote frame)."""


DriveContracts = OdriveContract | Cia402Contract | MoteusContract
"""The drive profiles' message sets the monitor judges (each its own channel view)."""


class Analyzer:
    """Consumes frames of any number of channels; judges each channel on its own.

    Parameters
    ----------
    contract
        The DBC contract (a :class:`loader_rt.codec.Contract`, or a
        :class:`loader_rt.codec.Codec` whose contract is used; its own E2E state
        is not touched: every channel gets a fresh one), or an ODrive profile's
        message set (:class:`loader_rt.odrive.contract.OdriveContract`: CANSimple
        channels, :mod:`loader_rt.monitor.cansimple`), or a CiA 402 profile's
        (:class:`loader_rt.cia402.contract.Cia402Contract`: CANopen channels,
        :mod:`loader_rt.monitor.canopen_view`), or a moteus profile's
        (:class:`loader_rt.moteus.contract.MoteusContract`: CAN FD channels,
        :mod:`loader_rt.monitor.moteus_view`).
    settings
        Tolerances, expected-period sources, the bus bit rate.
    keep
        Optional id filter ``(arbitration_id, is_extended) -> bool``; frames it
        refuses count only in the bus load and ``filtered_out``.
    """

    def __init__(self, contract: Contract | Codec | DriveContracts | None = None,
                 settings: MonitorSettings | None = None, *,
                 keep: Callable[[int, bool], bool] | None = None) -> None:
        if isinstance(contract, Codec):
            contract = contract.contract
        self.contract: Contract | DriveContracts = contract or Contract()
        self.settings = settings or MonitorSettings()
        known = {m.name for m in self.contract.messages()}
        for name, _ in self.settings.cycle_overrides:
            if name not in known:
                raise ConfigError(f"--cycle: the DBC has no message {name!r}")
        self.keep = keep
        self.events = EventLog(self.settings.max_events)
        self.channels: dict[str, ChannelBase] = {}
        self.frames = 0
        self.first_s = math.nan
        self.last_s = math.nan
        self.truncation: tuple[str, int, float] | None = None
        """``(reason, at_byte, last frame time)`` of a log cut short (see :meth:`mark_truncated`)."""

    # ----------------------------------------------------------------- feeding
    def channel(self, name: str = "") -> ChannelBase:
        """The analyzer of channel ``name`` (created on its first frame)."""
        ch = self.channels.get(name)
        if ch is None:
            ch = self.channels[name] = self._new_channel(name, self.events)
        return ch

    def _new_channel(self, name: str, events: EventLog) -> ChannelBase:
        if isinstance(self.contract, OdriveContract):
            return CanSimpleChannel(name, self.contract, self.settings, events)
        if isinstance(self.contract, Cia402Contract):
            return CanOpenChannel(name, self.contract, self.settings, events)
        if isinstance(self.contract, MoteusContract):
            return MoteusChannel(name, self.contract, self.settings, events)
        return ChannelAnalyzer(name, self.contract, self.settings, events)

    def feed(self, arbitration_id: int, data: bytes, timestamp_s: float, *,
             is_extended_id: bool = False, is_fd: bool = False, bitrate_switch: bool = False,
             is_remote: bool = False, is_error: bool = False, channel: str = "",
             dlc: int | None = None) -> Verdict:
        """Account one frame seen on the bus at ``timestamp_s`` (the bus's own time)."""
        self.frames += 1
        if self.frames == 1:
            self.first_s = timestamp_s
        self.last_s = timestamp_s if self.frames == 1 else max(self.last_s, timestamp_s)
        return self.channel(channel).feed(
            arbitration_id, data, timestamp_s, extended=is_extended_id, fd=is_fd,
            brs=bitrate_switch, remote=is_remote, error=is_error, dlc=dlc, keep=self.keep)

    def feed_frame(self, frame: Any) -> Verdict:
        """Account a :class:`Frame` or a python-can ``Message`` (duck-typed)."""
        timestamp = getattr(frame, "timestamp_s", None)
        if timestamp is None:
            timestamp = frame.timestamp
        channel = getattr(frame, "channel", "")
        return self.feed(
            frame.arbitration_id,
            bytes(frame.data),
            float(timestamp),
            is_extended_id=bool(frame.is_extended_id),
            is_fd=bool(frame.is_fd),
            bitrate_switch=bool(frame.bitrate_switch),
            is_remote=bool(getattr(frame, "is_remote_frame", False)
                           or getattr(frame, "is_remote", False)),
            is_error=bool(getattr(frame, "is_error_frame", False)
                          or getattr(frame, "is_error", False)),
            channel="" if channel is None else str(channel),
            dlc=getattr(frame, "dlc", None),
        )

    def feed_all(self, frames: Iterable[Any]) -> int:
        """Feed every frame of ``frames``; returns how many were fed."""
        n = 0
        for frame in frames:
            self.feed_frame(frame)
            n += 1
        return n

    def check_timeouts(self, now_s: float) -> None:
        """Raise ``stopped`` events for messages silent at ``now_s`` (bus time)."""
        for ch in self.channels.values():
            ch.check_timeouts(now_s)

    def finish(self, end_s: float | None = None) -> None:
        """The end of the observation (a log's last frame by default): judge what is
        still waiting for a FeelConfig against the DBC, raise the open timeouts."""
        end = self.last_s if end_s is None else end_s
        for ch in self.channels.values():
            ch.fall_back()
            if not math.isnan(end):
                ch.check_timeouts(end)

    # ----------------------------------------------------------------- results
    @property
    def primary(self) -> ChannelBase:
        """The busiest channel (an empty one if no frame was seen)."""
        if not self.channels:
            return self._new_channel("", EventLog(1))
        return max(self.channels.values(), key=lambda c: c.frames)

    @property
    def loop_latency(self) -> dict[str, DurationStats]:
        """Loop latency per axis of the busiest channel."""
        return self.primary.latency.per_axis

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame (frame timestamps)."""
        return self.last_s - self.first_s if self.frames > 1 else 0.0

    def seen(self) -> list[MessageStats]:
        """Statistics of every DBC message that appeared, channel by channel."""
        return [s for _, ch in sorted(self.channels.items()) for s in ch.seen()]

    def absent(self) -> list[str]:
        """Expected DBC messages never seen (``Name@channel`` with several channels)."""
        if not any(ch.carries_traffic() for ch in self.channels.values()):
            # no DBC message on any channel (or no frame at all): every one is absent
            return [s.name for s in self.primary.expected()]
        return [n if len(self.channels) == 1 else f"{n}@{name}"
                for name, ch in sorted(self.channels.items()) for n in ch.absent()]

    def message(self, name: str, channel: str | None = None) -> MessageStats:
        """Statistics of the DBC message ``name`` (of ``channel``, default the busiest)."""
        ch = self.primary if channel is None else self.channels[channel]
        for stats in ch.messages.values():
            if stats.name == name:
                return stats
        raise KeyError(name)

    def totals(self) -> dict[str, int]:
        """Verdict totals over all channels (``stopped`` also counts a silent run)."""
        out: dict[str, int] = {}
        for ch in self.channels.values():
            for key, value in ch.totals().items():
                out[key] = out.get(key, 0) + value
        if not self.channels:
            out = {k: 0 for k in ("late", "lost", "missed_estimated", "missed", "e2e",
                                  "stopped", "errors", "remote")}
            out["absent"] = len(self.absent())
        out["silent"] = int(self.frames == 0)
        out["truncated"] = int(self.truncation is not None)
        return out

    def gated(self, conditions: Iterable[str]) -> list[str]:
        """Those of ``conditions`` (names from :data:`GATES`) that occurred."""
        totals = self.totals()
        hits = []
        for c in conditions:
            value = totals[c] + (totals["silent"] if c in ("stopped", "absent") else 0)
            if value > 0:
                hits.append(c)
        return hits

    def report(self) -> dict[str, Any]:
        """The JSON-shaped summary (see ``loader-rt monitor --help`` and the README).

        The top level holds the settings, ``channels`` (each channel's own figures,
        by name), ``all_channels`` (every count summed over the channels: nothing
        else is summed anywhere), the events (each naming its ``channel``; the view
        writes ``Message@channel`` when there are several), the log's ``truncated``
        verdict and whether the run was ``silent``.
        """
        channels = {name: ch.report() for name, ch in sorted(self.channels.items())}
        return {
            "bitrate": self.settings.bitrate,
            "late_tolerance": self.settings.late_tolerance,
            "stop_cycles": self.settings.stop_cycles,
            "channels": channels,
            "all_channels": {
                "channels": len(channels),
                "duration_s": round(self.duration_s, 6),
                "frames": self.frames,
                "data_frames": sum(c["data_frames"] for c in channels.values()),
                "error_frames": sum(c["error_frames"] for c in channels.values()),
                "remote_frames": sum(sum(c["remote_frames"].values())
                                     for c in channels.values()),
                "filtered_out": sum(c["filtered_out"] for c in channels.values()),
                "absent": self.absent(),
                "totals": self.totals(),
            },
            "silent": self.frames == 0,
            "truncated": self.truncated_report(),
            "events": [
                {"t_s": round(e.timestamp_s, 6), "kind": e.kind, "message": e.message,
                 "channel": e.channel, "detail": e.detail, "count": e.count}
                for e in self.events
            ],
        }

    # ---------------------------------------------------------------- truncation
    def mark_truncated(self, reason: str, at_byte: int) -> None:
        """The log ended before its writer finished it (``reason``, after ``at_byte``
        bytes): every frame before the cut was fed; the verdict is ``truncated``."""
        self.truncation = (reason, at_byte, self.last_s)

    def truncated_report(self) -> dict[str, Any] | None:
        """``{"at_s", "into_log_s", "at_byte", "reason", "verdict"}`` of a cut log (the
        last frame's time, and from the first), else None."""
        if self.truncation is None:
            return None
        reason, at_byte, at_s = self.truncation
        into = at_s - self.first_s
        when = ("before its first frame" if math.isnan(at_s)
                else f"{into:.6f} s into the log")
        return {"at_s": None if math.isnan(at_s) else round(at_s, 6),
                "into_log_s": None if math.isnan(at_s) else round(into, 6),
                "at_byte": at_byte, "reason": reason,
                "verdict": f"truncated at {when} (byte {at_byte}): {reason}"}
