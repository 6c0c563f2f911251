"""The virtual loader reports every k-th sample (loader.state_period_s) and integrates every one."""

from __future__ import annotations

import uuid

from loader_rt.bus import open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile, state_samples
from loader_rt.messages import Axis, LoaderState
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Step


def _rig(skip: frozenset[int] = frozenset()) -> tuple[list[int], list[tuple[Axis, float]], int]:
    profile = load_profile("dms-pitch")  # T = 1/32 s, loader 1/1024 s: a state every 4th
    dt = profile.loader.sample_period_s
    channel = f"state-rate-{uuid.uuid4().hex}"
    loader_bus = open_bus(BusConfig(interface="virtual", channel=channel))
    fc_bus = open_bus(BusConfig(interface="virtual", channel=channel))
    seen: list[tuple[Axis, float]] = []
    loader = VirtualLoader(profile, loader_bus, pilot={Axis.PITCH: Step(20.0, 0.0)},
                           observer=lambda ax, t, x, f: seen.append((ax, t)))
    codec = Codec()
    reported: list[int] = []
    try:
        for i in range(64):
            if i in skip:
                continue
            loader.sample(i * dt)
            while (frame := fc_bus.recv(timeout=0)) is not None:
                assert isinstance(codec.decode(frame.arbitration_id, bytes(frame.data)),
                                  LoaderState)
                reported.append(i)
    finally:
        loader_bus.shutdown()
        fc_bus.shutdown()
    assert codec.counter_jumps == 0  # the alive counter counts frames sent, not samples
    return reported, seen, state_samples(profile)


def test_states_on_every_kth_sample_and_the_observer_sees_every_sample() -> None:
    reported, seen, k = _rig()
    assert k == 4
    assert reported == list(range(0, 64, 4))  # every 4th sample: 8 per 1/32 s frame
    assert [t for _, t in seen] == [i / 1024 for i in range(64)]


def test_a_skipped_reporting_sample_moves_the_state_to_the_next_sample() -> None:
    reported, _, _ = _rig(skip=frozenset({8, 20, 21}))
    assert reported == [0, 4, 9, 12, 16, 22, 24, *range(28, 64, 4)]
