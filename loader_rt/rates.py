"""One rate plan: every period and decimation of a configuration, computed once.

The wire contract (:mod:`loader_rt.codec`) declares what a frame is and its
fastest rate (the DBC cycle time); the profile declares the frame period ``T``,
the loader's state period and the gradient command's on-change bounds. This
module turns the two into the numbers every node uses:

* a cyclic message of the feel computer goes out every
  :func:`loader_rt.config.frames_every` ``(c, T)`` frames (the one decimation
  rule: the DBC cycle time is the fastest rate, so never more than once a frame);
* ``LoaderState`` every ``state_period_s`` (:func:`loader_rt.config.state_period_s`),
  i.e. every ``state_frames`` frames and every ``state_samples`` loader samples;
* ``GradientCmd`` on change, at most every ``gradient_min_frames`` and at least
  every ``gradient_refresh_frames`` frames (its DBC cycle time is its refresh bound).

:class:`RatePlan` is made once (``RatePlan.from_profile``) and read by the
start-up budget check (:class:`BusBudget`, :mod:`loader_rt.runtime.budget`), the
frame loop's link, the plant and the monitor, so a rate is computed in one room.
Pure: no I/O; the contract is read through its ``messages()``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from loader_rt.codec import frame_bits
from loader_rt.config import Profile, frames_every, state_frames, state_period_s, state_samples
from loader_rt.errors import ConfigError
from loader_rt.fd import fd_frame_time
from loader_rt.messages import Axis, CommandMode, GradientCommand, LoaderState, Message


class _Info(Protocol):
    """What the plan reads of one contract message (``loader_rt.codec.MessageInfo``)."""

    @property
    def name(self) -> str: ...
    @property
    def frame_id(self) -> int: ...
    @property
    def length(self) -> int: ...
    @property
    def cycle_time_s(self) -> float | None: ...
    @property
    def axis(self) -> Axis | None: ...
    @property
    def message_type(self) -> type[Message]: ...
    @property
    def streamed_in(self) -> CommandMode | None: ...
    @property
    def own_period_s(self) -> float | None: ...


class WireContract(Protocol):
    """The contract a rate plan is made for: its messages (the DBC's, or a drive's)."""

    def messages(self) -> Iterable[_Info]: ...


@dataclass(frozen=True, slots=True)
class DriveMessageInfo:
    """One message of a drive's protocol (ODrive, moteus, CiA 402), as the rate plan
    and the budget read it."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    axis: Axis | None
    message_type: type[Message]
    streamed_in: CommandMode | None = None
    own_period_s: float | None = None
    """The drive's own period (its configured rate), not one of the host's frames."""
    is_fd: bool = False


class DriveContract:
    """A drive protocol's :class:`WireContract`: the messages of its configured drives,
    built once from ``config`` at the frame period (the subclass's :meth:`_build`)."""

    def __init__(self, config: Any, period_s: float) -> None:
        self.config = config
        self.period_s = period_s
        self._infos = tuple(self._build())

    def _build(self) -> Iterable[DriveMessageInfo]:
        raise NotImplementedError

    def messages(self) -> tuple[DriveMessageInfo, ...]:
        return self._infos


# --------------------------------------------------------------------------- budget
@dataclass(frozen=True, slots=True)
class LoadShare:
    """One message's part of a bus budget."""

    name: str
    period_s: float
    """Shortest period at which the configuration sends it (its worst-case rate)."""
    bits: float
    """Bits a frame occupies unstuffed (:func:`loader_rt.codec.frame_bits`; a CAN FD
    frame's time in nominal bits, :func:`loader_rt.fd.fd_frame_time`)."""
    worst_bits: float
    """... with worst-case stuffing."""

    def load(self, bitrate_bit_per_s: float, *, worst_case: bool = False) -> float:
        """Fraction of the bus this message takes."""
        return (self.worst_bits if worst_case else self.bits) / self.period_s / bitrate_bit_per_s


@dataclass(frozen=True, slots=True)
class BusBudget:
    """The bus load a configuration puts on its bus (see :func:`budget`)."""

    bitrate_bit_per_s: float
    shares: tuple[LoadShare, ...]

    @property
    def typical(self) -> float:
        """Load without stuff bits (fraction of the bit rate)."""
        return sum(m.load(self.bitrate_bit_per_s) for m in self.shares)

    @property
    def worst(self) -> float:
        """Load with worst-case stuffing (fraction of the bit rate)."""
        return sum(m.load(self.bitrate_bit_per_s, worst_case=True) for m in self.shares)

    def largest(self, n: int = 3) -> list[LoadShare]:
        """The ``n`` messages that take the most of the bus (worst case)."""
        return sorted(self.shares, key=lambda m: (-m.worst_bits / m.period_s, m.name))[:n]

    def describe(self, n: int = 3) -> str:
        """``LoaderState_Pitch 3.4 %, ...``: the largest contributors, worst case."""
        return ", ".join(f"{m.name} {100 * m.load(self.bitrate_bit_per_s, worst_case=True):.1f} %"
                         for m in self.largest(n))

    def as_dict(self) -> dict[str, object]:
        """The run summary's ``bus_load`` block (percent, per message at worst case)."""
        rate = self.bitrate_bit_per_s
        return {
            "bitrate": rate,
            "typical_percent": round(100 * self.typical, 2),
            "worst_percent": round(100 * self.worst, 2),
            "messages": {m.name: {"period_ms": round(m.period_s * 1e3, 6),
                                  "worst_percent": round(100 * m.load(rate, worst_case=True), 3)}
                         for m in self.shares},
        }


def budget(contract: WireContract, periods: Mapping[int, float],
           bitrate_bit_per_s: float, data_bitrate_bit_per_s: float = 0.0) -> BusBudget:
    """The bus load of ``contract``'s frames sent at ``periods`` (frame id -> seconds).

    A message absent from ``periods`` is not sent; an id ``periods`` names that the
    contract does not know is a ``ValueError``, as is a period that is not positive.
    A message whose info says ``is_fd`` (a moteus contract's) is a CAN FD frame on an
    extended id, its data phase at ``data_bitrate_bit_per_s`` (0: the nominal rate).
    """
    infos = {m.frame_id: m for m in contract.messages()}
    shares = []
    for arb_id in sorted(periods):
        info = infos.get(arb_id)
        if info is None:
            raise ValueError(f"frame id 0x{arb_id:x} is not in the contract")
        period = periods[arb_id]
        if not period > 0:
            raise ValueError(f"{info.name}: period must be positive, got {period!r}")
        if getattr(info, "is_fd", False):  # (the classic contracts have no such field)
            t = fd_frame_time(info.length, extended=True,
                              bitrate_switch=data_bitrate_bit_per_s > bitrate_bit_per_s,
                              nominal_bitrate=bitrate_bit_per_s,
                              data_bitrate=data_bitrate_bit_per_s or None)
            shares.append(LoadShare(info.name, period, t.unstuffed, t.stuffed))
            continue
        shares.append(LoadShare(info.name, period, frame_bits(info.length),
                                frame_bits(info.length, worst_case=True)))
    return BusBudget(float(bitrate_bit_per_s), tuple(shares))


# --------------------------------------------------------------------------- the plan
@dataclass(frozen=True, slots=True)
class RatePlan:
    """Every period and decimation of one configuration on one contract."""

    period_s: float
    """The feel computer's frame period ``T``."""
    state_sent_s: float
    """The loader's ``LoaderState`` period (``loader.state_period_s`` or its default)."""
    state_period_s: float
    """The period at which the feel computer consumes states, ``max(T, state_sent_s)``
    (announced in ``FeelConfig``; a state id's E2E receive cycle)."""
    state_frames: int
    """Frames per state (1 when states come at least once a frame)."""
    state_samples: int
    """Loader samples per state (the loader reports every this many samples)."""
    gradient_refresh_frames: int
    """``GradientCmd`` goes out at least every this many frames (the loader's watchdog)."""
    gradient_min_frames: int
    """... and at most every this many frames on change (``gradient_min_period_s``)."""
    every: Mapping[int, int]
    """Frame id -> frames between two sends of each cyclic message the feel computer
    sends by decimation (its DBC cycle time over ``T``)."""
    periods: Mapping[int, float]
    """Frame id -> the shortest period at which the configuration puts it on the bus
    (the loaded axes, the configured mode): the budget's input."""
    bitrate_bit_per_s: float
    data_bitrate_bit_per_s: float = 0.0
    """The CAN FD data phase's bit rate (``bus.data_bitrate``; 0: none)."""

    @classmethod
    def from_profile(cls, profile: Profile, contract: WireContract) -> RatePlan:
        """The plan of ``profile`` on ``contract``; ``ConfigError`` if the gradient
        refresh is slower than the contract's cycle time allows (a monitor would judge
        it late)."""
        t = profile.period_s
        sent = state_period_s(profile)
        every: dict[int, int] = {}
        periods: dict[int, float] = {}
        axes = {a.axis for a in profile.axes}
        refresh = frames_every(profile.gradient_refresh_s, t)
        minimum = frames_every(profile.gradient_min_period_s or t, t)
        for info in contract.messages():
            cycle = info.cycle_time_s
            if cycle:
                every[info.frame_id] = frames_every(cycle, t)
            if info.message_type is GradientCommand and cycle and refresh * t > \
                    every[info.frame_id] * t + 1e-9:
                raise ConfigError(
                    f"gradient_refresh_s {profile.gradient_refresh_s:g} s sends GradientCmd "
                    f"every {refresh * t * 1e3:g} ms, slower than the DBC's cycle time allows "
                    f"({every[info.frame_id] * t * 1e3:g} ms at this frame period): a monitor "
                    "would judge it late")
            if (info.axis is not None and info.axis not in axes) or (
                    info.streamed_in is not None and info.streamed_in is not profile.mode):
                continue
            if info.own_period_s:
                periods[info.frame_id] = info.own_period_s
            elif info.message_type is LoaderState:
                periods[info.frame_id] = sent
            elif info.message_type is GradientCommand:
                periods[info.frame_id] = minimum * t
            elif cycle:
                periods[info.frame_id] = every[info.frame_id] * t
        return cls(period_s=t, state_sent_s=sent, state_period_s=max(t, sent),
                   state_frames=state_frames(profile), state_samples=state_samples(profile),
                   gradient_refresh_frames=refresh, gradient_min_frames=minimum,
                   every=every, periods=periods, bitrate_bit_per_s=float(profile.bus.bitrate),
                   data_bitrate_bit_per_s=float(profile.bus.data_bitrate))

    def frames(self, frame_id: int) -> int:
        """Frames between two sends of ``frame_id`` (1: every frame, or not cyclic)."""
        return self.every.get(frame_id, 1)

    def budget(self, contract: WireContract) -> BusBudget:
        """What this configuration puts on its bus (one daemon's traffic: sum the
        periods of several for a shared bus)."""
        return budget(contract, self.periods, self.bitrate_bit_per_s,
                      self.data_bitrate_bit_per_s)


def configured_budget(profile: Profile, contract: WireContract) -> BusBudget:
    """What ``profile`` puts on its bus under ``contract`` (its rate plan's budget)."""
    return RatePlan.from_profile(profile, contract).budget(contract)


__all__ = ["BusBudget", "DriveContract", "DriveMessageInfo", "LoadShare", "RatePlan", "WireContract", "budget", "configured_budget"]
