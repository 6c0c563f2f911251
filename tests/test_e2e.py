"""The E2E Profile 1 receiver state machine (loader_rt.e2e) and Codec.receive."""

from __future__ import annotations

import random

import pytest
from e2e.p01 import e2e_p01_protect
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.codec import Codec
from loader_rt.e2e import USABLE, P01Config, P01Receiver, P01Status
from loader_rt.messages import Axis, CommandMode, ForceCommand, GradientCommand, LoaderState

S = P01Status


def statuses(rx: P01Receiver, counters: list[int | None]) -> list[P01Status]:
    """None = a receive cycle without a frame."""
    return [rx.no_new_data() if c is None else rx.check(c, True) for c in counters]


@pytest.mark.parametrize(("counters", "expected"), [
    pytest.param([0, 1, 2, 3, 4], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.OK], id="initial-sync-ok"),
    pytest.param([0, 1, 2, 3, 3, 4], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.REPEATED, S.OK],
                 id="repeat-is-not-new-data"),
    pytest.param([0, 1, 2, 3, 5, 8], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.OKSOMELOST,
                                      S.OKSOMELOST], id="some-lost"),
    pytest.param([0, 1, 2, 3, 8, 9, 10, 11], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.WRONGSEQUENCE,
                                              S.SYNC, S.SYNC, S.OK], id="jump-resyncs"),
    pytest.param([13, 14, 0, 1], [S.INITIAL, S.SYNC, S.SYNC, S.OK], id="wraps-at-15"),
    pytest.param([0, 1, 2, 3, None, None, 6], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.NONEWDATA,
                                               S.NONEWDATA, S.OKSOMELOST],
                 id="no-new-data-widens-the-window"),
    pytest.param([0, 1, 2, 3, 1], [S.INITIAL, S.SYNC, S.SYNC, S.OK, S.WRONGSEQUENCE],
                 id="an-older-frame-replayed"),
])
def test_p01_statuses(counters: list[int | None], expected: list[P01Status]) -> None:
    assert statuses(P01Receiver(P01Config(max_delta_counter_init=3, sync_counter_init=2)),
                    counters) == expected


def test_too_long_without_new_data_needs_resync() -> None:
    rx = P01Receiver(P01Config(max_delta_counter_init=3, max_no_new_or_repeated_data=1,
                               sync_counter_init=1))
    assert statuses(rx, [0, 1, 2, None, None, 5, 6]) == [
        S.INITIAL, S.SYNC, S.OK, S.NONEWDATA, S.NONEWDATA, S.SYNC, S.OK]


def test_wrong_crc_changes_nothing() -> None:
    rx = P01Receiver()
    statuses(rx, [0, 1, 2, 3])
    assert rx.check(9, False) is S.WRONGCRC
    assert rx.check(4, True) is S.OK


def test_trust_initial_uses_the_first_frame() -> None:
    cfg = P01Config(trust_initial=True, sync_counter_init=1)
    rx = P01Receiver(cfg)
    assert statuses(rx, [4, 5]) == [S.INITIAL, S.OK]
    assert S.INITIAL in cfg.usable and S.INITIAL not in USABLE


def test_two_interleaved_senders_never_look_like_one_good_stream() -> None:
    """A second sender on the same id (its own counter) breaks the sequence: the
    receiver never reports a long OK run while both are on the bus."""
    rng = random.Random(3)
    rx = P01Receiver()
    a, b = 0, rng.randrange(15)
    seen = []
    for i in range(400):
        if i % 2:
            seen.append(rx.check(a, True))
            a = (a + 1) % 15
        else:
            seen.append(rx.check(b, True))
            b = (b + 1) % 15
    usable = sum(s in USABLE for s in seen)
    assert usable < len(seen) // 4


@given(st.lists(st.integers(0, 14), min_size=1, max_size=60))
def test_usable_frames_always_advance_the_counter_within_the_window(cs: list[int]) -> None:
    cfg = P01Config()
    rx = P01Receiver(cfg)
    last = None
    for c in cs:
        status = rx.check(c, True)
        if status in USABLE:
            assert last is not None
            assert 1 <= (c - last) % 15 <= cfg.max_delta_counter_init
        if status not in (S.REPEATED,):
            last = c


def test_codec_receive_classifies_and_counts() -> None:
    tx, rx = Codec(), Codec()
    frames = [tx.encode(LoaderState(Axis.PITCH, 0.001 * i, 0.0, 0.0, True,
                                    CommandMode.LEGACY, False, False)) for i in range(8)]
    got = [rx.receive(*f) for f in frames[:4]]
    assert [g.status for g in got] == [S.INITIAL, S.SYNC, S.SYNC, S.OK]
    assert [g.usable for g in got] == [False, False, False, True]
    assert rx.syncing == 3
    again = rx.receive(*frames[3])
    assert again.kind == "repeated" and not again.usable and rx.rejected["repeated"] == 1
    jump = rx.receive(*frames[6])
    assert jump.status is S.OKSOMELOST and jump.usable and rx.counter_jumps == 2
    assert rx.receive(*frames[2]).kind == "sequence"  # an older frame replayed
    arb_id, data = frames[0]
    bad = rx.receive(arb_id, bytes([data[0] ^ 1]) + data[1:])
    assert bad.kind == "crc" and bad.status is S.WRONGCRC and rx.rejected["crc"] == 1


def test_codec_receive_rejects_a_negative_gradient_as_out_of_range() -> None:
    """The DBC range of Gradient is 0..25000 N/m: a negative K is never decoded."""
    tx, rx = Codec(), Codec(e2e=P01Config(trust_initial=True))
    arb_id, data = tx.encode(GradientCommand(Axis.PITCH, 100.0, 0.0, 0.0))
    raw = int.from_bytes(data, "little")
    k_raw = (-25000 * 20) & ((1 << 20) - 1)  # -25000 N/m at 0.05 N/m, 20 bit
    raw = (raw & ~(((1 << 20) - 1) << 12)) | (k_raw << 12)
    buf = bytearray(raw.to_bytes(8, "little"))
    e2e_p01_protect(buf, 0x1000 + arb_id, increment_counter=False)
    got = rx.receive(arb_id, bytes(buf))
    assert got.kind == "range" and got.message is None
    assert rx.receive(*tx.encode(ForceCommand(Axis.PITCH, 1.0))).usable
