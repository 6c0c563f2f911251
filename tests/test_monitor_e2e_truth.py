"""One E2E truth: a corrupt-frame corpus through the daemon's receive path
(the loop's link, ``DbcLink.receive``, on a real virtual bus) and through the monitor, frame by frame.

Both must classify every frame the same way (accepted, syncing, or the reject
kind), because both run the codec's one checker (``Codec.receive``: stateless
checks, the E2E Profile 1 receiver of the id, the signal ranges). The corpus is
built with the real encoder and the real CRC (``autosar-e2e``), then mutated.
"""

from __future__ import annotations

import random
import uuid
from collections import Counter

import pytest
from e2e.p01 import e2e_p01_protect

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile
from loader_rt.messages import Axis, CommandMode, LoaderState
from loader_rt.monitor.analyzer import Analyzer
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.loop import FeelLoop

PROFILE = load_profile("dms-pitch")
STATE_ID = 0x100
DATA_ID = 0x1100


def _state(k: int) -> LoaderState:
    return LoaderState(Axis.PITCH, 0.001 * (k % 50), 0.01, 2.0, True, CommandMode.LEGACY,
                       False, False)


def _protected(data: bytes, counter: int) -> bytes:
    """``data`` with alive counter ``counter`` and a valid CRC (a well-formed forgery)."""
    buf = bytearray(data)
    buf[1] = (buf[1] & 0xF0) | counter
    e2e_p01_protect(buf, DATA_ID, increment_counter=False)
    return bytes(buf)


class Corpus:
    """Frames of LoaderState_Pitch from one sender, with the mutations appended."""

    def __init__(self) -> None:
        self.codec = Codec()
        self.k = 0
        self.sent: list[bytes] = []
        self.frames: list[tuple[str, bytes]] = []

    def _next(self) -> bytes:
        self.k += 1
        _, data = self.codec.encode(_state(self.k))
        self.sent.append(data)
        return data

    def good(self, n: int = 1) -> None:
        for _ in range(n):
            self.frames.append(("good", self._next()))

    def skip(self, n: int) -> None:
        for _ in range(n):
            self._next()  # sent, never received: lost

    def flip(self, byte: int, bit: int) -> None:
        data = bytearray(self._next())
        data[byte] ^= 1 << bit
        self.frames.append(("flip", bytes(data)))

    def duplicate(self) -> None:
        self.frames.append(("duplicate", self.sent[-1]))

    def conflict(self) -> None:
        other = bytearray(self.sent[-1])
        other[4] ^= 0x01  # other content, same counter, valid CRC: a second sender
        self.frames.append(("conflict", _protected(bytes(other), other[1] & 0x0F)))

    def invalid_counter(self) -> None:
        self.frames.append(("counter15", _protected(self._next(), 15)))

    def short(self) -> None:
        self.frames.append(("short", self._next()[:7]))

    def out_of_range(self) -> None:
        data = bytearray(self._next())
        value = int.from_bytes(data, "little") | (0x7FFF << 16)  # Position raw 32767 > 32000
        data[:] = value.to_bytes(8, "little")
        self.frames.append(("range", _protected(bytes(data), data[1] & 0x0F)))

    def replay(self, back: int) -> None:
        self.frames.append(("replay", self.sent[-back]))

    def noise(self, rng: random.Random) -> None:
        self.frames.append(("noise", bytes(rng.randrange(256) for _ in range(8))))


def hand_corpus() -> Corpus:
    c = Corpus()
    c.good(5)
    c.flip(5, 3)
    c.good(2)
    c.duplicate()
    c.conflict()
    c.good()
    c.invalid_counter()
    c.good()
    c.short()
    c.good(2)
    c.skip(2)
    c.good()            # 2 lost: OKSOMELOST, usable
    c.skip(6)
    c.good(4)           # 6 lost: WRONGSEQUENCE, then SYNC
    c.out_of_range()
    c.good(2)
    c.replay(8)
    c.good(4)
    return c


def random_corpus(seed: int, n: int = 400) -> Corpus:
    rng = random.Random(seed)
    c = Corpus()
    c.good(3)
    actions = [("good", 12), ("skip", 2), ("flip", 2), ("duplicate", 1), ("conflict", 1),
               ("counter15", 1), ("short", 1), ("range", 1), ("replay", 1), ("noise", 1)]
    names = [a for a, w in actions for _ in range(w)]
    while len(c.frames) < n:
        action = rng.choice(names)
        if action == "good":
            c.good()
        elif action == "skip":
            c.skip(rng.randint(1, 8))
        elif action == "flip":
            c.flip(rng.randrange(8), rng.randrange(8))
        elif action == "duplicate":
            c.duplicate()
        elif action == "conflict":
            c.conflict()
        elif action == "counter15":
            c.invalid_counter()
        elif action == "short":
            c.short()
        elif action == "range":
            c.out_of_range()
        elif action == "replay":
            c.replay(rng.randint(2, min(20, len(c.sent))))
        else:
            c.noise(rng)
    return c


def daemon_verdicts(corpus: Corpus) -> list[str]:
    """Each frame alone in one loop frame, through the loop's link (``DbcLink.receive``) on a virtual bus."""
    channel = f"e2e-truth-{uuid.uuid4().hex}"
    config = BusConfig(interface="virtual", channel=channel)
    sender, node = open_bus(config), open_bus(config)
    try:
        clock = SimulatedClock()
        loop = FeelLoop(PROFILE, node, clock=clock)
        verdicts = []
        for i, (_, data) in enumerate(corpus.frames):
            clock.set(i * PROFILE.period_s)
            errors, info = Counter(loop.rx_errors), Counter(loop.rx_info)
            sender.send(make_frame(STATE_ID, data))
            loop.link.receive(clock.now())
            new_errors = loop.rx_errors - errors
            new_info = loop.rx_info - info
            if new_errors:
                (kind,) = new_errors
                verdicts.append(kind)
            elif new_info:
                (kind,) = new_info
                verdicts.append(kind)
            else:
                verdicts.append("ok")
        return verdicts
    finally:
        sender.shutdown()
        node.shutdown()


def monitor_verdicts(corpus: Corpus) -> list[str]:
    analyzer = Analyzer()
    return [analyzer.feed(STATE_ID, data, 0.001 * i).kind
            for i, (_, data) in enumerate(corpus.frames)]


def test_the_hand_corpus_covers_every_verdict() -> None:
    verdicts = monitor_verdicts(hand_corpus())
    assert set(verdicts) == {"ok", "syncing", "crc", "repeated", "conflict", "counter",
                             "length", "sequence", "range"}


def test_hand_corpus_classified_identically() -> None:
    corpus = hand_corpus()
    daemon = daemon_verdicts(corpus)
    monitor = monitor_verdicts(corpus)
    labels = [label for label, _ in corpus.frames]
    assert list(zip(labels, monitor, strict=True)) == list(zip(labels, daemon, strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_random_corpus_classified_identically(seed: int) -> None:
    corpus = random_corpus(seed)
    daemon = daemon_verdicts(corpus)
    monitor = monitor_verdicts(corpus)
    mismatches = [(i, corpus.frames[i][0], d, m)
                  for i, (d, m) in enumerate(zip(daemon, monitor, strict=True)) if d != m]
    assert not mismatches
    assert len(set(daemon)) >= 6  # the corpus exercises most verdicts
