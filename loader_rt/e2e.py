"""The AUTOSAR E2E Profile 1 receiver state machine (``E2E_P01Check``), one per message.

Pure: no clock, no I/O, no CRC arithmetic (the codec computes the CRC with
``autosar-e2e`` and hands the verdict in). Every receiving node (the feel
computer, the virtual loader, the monitor) keeps one :class:`P01Receiver` per
frame id it consumes, so all of them judge a frame's sequence the same way.

The model is the profile's own check (AUTOSAR E2E library, Profile 1):

- the first valid frame after start (or a reset) is ``INITIAL``: the counter
  is learnt, the data is not yet trusted, and (stricter than the profile, which
  trusts the second frame) the next ``SyncCounterInit`` good frames are
  ``SYNC``: a sequence must be seen before its data drives a stick;
- a counter delta of 0 is ``REPEATED`` (not new data: a stuck sender, or a
  replay of the last frame);
- a delta of 1 is ``OK``; ``2 .. MaxDeltaCounter`` is ``OKSOMELOST`` (frames
  were lost, the data is new and usable);
- a larger delta is ``WRONGSEQUENCE``: a replay of an older frame, a second
  sender, or a long gap. The receiver re-synchronises on the new counter and
  reports ``SYNC`` for ``SyncCounterInit`` consecutive good frames before
  it reports ``OK`` again;
- a check call with no frame is ``NONEWDATA``; ``MaxDeltaCounter`` grows by
  one per such call (time passes, so a larger gap is expected; the profile
  also widens it on calls with data, which would make ``MaxDeltaCounterInit``
  one more than it says: here it is exactly the largest accepted delta), and after
  more than ``MaxNoNewOrRepeatedData`` such calls (or repeats) the next good
  frame starts a re-synchronisation;
- a failed CRC (or the invalid counter 15) is ``WRONGCRC`` and changes nothing.

Only ``OK`` and ``OKSOMELOST`` data may drive anything (:data:`USABLE`).

What E2E Profile 1 can and cannot detect (the contract's limits, stated in the DBC):

- detects: corruption (CRC8-SAE-J1850 over data id and payload: every 1- and
  2-bit error in our frame lengths; a random payload passes 1 time in 256),
  a frame on the wrong id (the data id is in the CRC), repetition, loss of up
  to 13 frames and out-of-window jumps of the 4-bit counter;
- cannot detect: a sender that knows the data id (any node with the DBC can
  build valid frames: second senders are found by *who* sends on an id, see
  the DBC's contract), a replay that continues the counter sequence, a
  delay shorter than 15 frames of the sender, or age at all: the counter
  wraps every 15 frames (15 ms at 1 kHz), so freshness beyond that comes from
  reception timestamps and the receiver's own timeouts.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

COUNTER_MODULUS = 15
"""Profile 1 alive counters run 0..14; 15 is invalid."""


class P01Status(enum.Enum):
    """``E2E_P01CheckStatusType``."""

    OK = "ok"
    NONEWDATA = "nonewdata"
    WRONGCRC = "wrongcrc"
    SYNC = "sync"
    INITIAL = "initial"
    REPEATED = "repeated"
    OKSOMELOST = "oksomelost"
    WRONGSEQUENCE = "wrongsequence"


USABLE = frozenset({P01Status.OK, P01Status.OKSOMELOST})
"""Statuses whose data may be used."""


@dataclass(frozen=True, slots=True)
class P01Config:
    """``E2E_P01ConfigType`` (the receiver parameters).

    Parameters
    ----------
    max_delta_counter_init
        Largest counter delta accepted between two consecutive valid frames
        (1 = no loss tolerated). At most 14.
    max_no_new_or_repeated_data
        Check calls without new data (or with repeats) tolerated before the
        next good frame must re-synchronise.
    sync_counter_init
        Consecutive good frames needed after a re-synchronisation.
    trust_initial
        Use the data of the first frame of a sequence (INITIAL) and skip the
        synchronisation after it (the profile's own behaviour). Off for the feel
        computer (a state must be in sequence before it drives a stick); on for the
        loader, whose commands also pass plausibility checks and whose first
        command or ENGAGE must act at once.
    """

    max_delta_counter_init: int = 3
    max_no_new_or_repeated_data: int = 14
    sync_counter_init: int = 2
    trust_initial: bool = False

    @property
    def usable(self) -> frozenset[P01Status]:
        """Statuses whose data may be used under this configuration."""
        return USABLE | {P01Status.INITIAL} if self.trust_initial else USABLE

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta_counter_init <= COUNTER_MODULUS - 1:
            raise ValueError("max_delta_counter_init must be 1..14")
        if not 0 <= self.max_no_new_or_repeated_data <= COUNTER_MODULUS - 1:
            raise ValueError("max_no_new_or_repeated_data must be 0..14")
        if not 0 <= self.sync_counter_init <= COUNTER_MODULUS - 1:
            raise ValueError("sync_counter_init must be 0..14")


class P01Receiver:
    """``E2E_P01CheckStateType`` plus the check, for one frame id.

    Call :meth:`check` for every received frame and :meth:`no_new_data` once per
    receive cycle in which nothing arrived on this id (a node that has no fixed
    receive cycle, such as the loader receiving commands, does not call it).
    """

    __slots__ = ("_last", "_max_delta", "_no_new", "_sync", "_waiting", "config",
                 "lost_data", "status")

    def __init__(self, config: P01Config | None = None) -> None:
        self.config = config or P01Config()
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (a sender restart): the next valid frame is INITIAL."""
        self._waiting = True
        self._last = 0
        self._max_delta = self.config.max_delta_counter_init
        self._no_new = 0
        self._sync = 0
        self.lost_data = 0
        """Frames lost before the last OKSOMELOST frame."""
        self.status = P01Status.NONEWDATA

    def _tick(self) -> None:
        if self._max_delta < COUNTER_MODULUS - 1:
            self._max_delta += 1

    def no_new_data(self) -> P01Status:
        """A receive cycle without a frame on this id."""
        self._tick()
        if self._no_new < COUNTER_MODULUS - 1:
            self._no_new += 1
        self.status = P01Status.NONEWDATA
        return self.status

    def check(self, counter: int, crc_ok: bool) -> P01Status:
        """Judge one received frame from its alive counter and its CRC verdict."""
        cfg = self.config
        if not crc_ok or not 0 <= counter < COUNTER_MODULUS:
            self.status = P01Status.WRONGCRC
            return self.status
        if self._waiting:
            self._waiting = False
            self._max_delta = cfg.max_delta_counter_init
            self._last = counter
            self._no_new = 0
            self._sync = 0 if cfg.trust_initial else cfg.sync_counter_init
            self.status = P01Status.INITIAL
            return self.status
        delta = (counter - self._last) % COUNTER_MODULUS
        if delta == 0:
            if self._no_new < COUNTER_MODULUS - 1:
                self._no_new += 1
            self.status = P01Status.REPEATED
            return self.status
        if delta > self._max_delta:
            # replay, second sender or long gap: re-synchronise on this counter
            self._no_new = 0
            self._sync = cfg.sync_counter_init
            self._last = counter
            self._max_delta = cfg.max_delta_counter_init
            self.status = P01Status.WRONGSEQUENCE
            return self.status
        self._max_delta = cfg.max_delta_counter_init
        self._last = counter
        self.lost_data = delta - 1
        if self._no_new > cfg.max_no_new_or_repeated_data:
            self._sync = cfg.sync_counter_init
        self._no_new = 0
        if self._sync > 0:
            self._sync -= 1
            self.status = P01Status.SYNC
        else:
            self.status = P01Status.OK if delta == 1 else P01Status.OKSOMELOST
        return self.status


__all__ = ["COUNTER_MODULUS", "USABLE", "P01Config", "P01Receiver", "P01Status"]
