"""The virtual loader over a real python-can ``virtual`` bus, with real codecs on both ends.

The test plays the feel computer in a simulated-clock lockstep: it sends its
frames first, then calls ``loader.sample(t)``, then reads the state frames.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import uuid
from collections.abc import Iterator

import pytest

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, Profile, load_profile
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)
from loader_rt.plant.dynamics import PilotForce
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Step

P = Axis.PITCH
DT = 0.001  # three-axis-1khz loader sample
LDT = load_profile("dms-pitch").loader.sample_period_s  # 1/1024 s: divides T = 1/32 s


class Rig:
    """Feel-computer side of the lockstep: its own bus and codec."""

    def __init__(self, profile: Profile, pilot: dict[Axis, PilotForce] | None = None,
                 state_every: int | None = 1) -> None:
        # state_every=1: a state frame per sample, so every sample can be inspected
        # (the reporting rate itself: tests/test_plant_state_rate.py)
        channel = f"plant-test-{uuid.uuid4().hex}"
        self.loader_bus = open_bus(BusConfig(interface="virtual", channel=channel))
        self.fc_bus = open_bus(BusConfig(interface="virtual", channel=channel))
        self.loader = VirtualLoader(profile, self.loader_bus, pilot=pilot,
                                    state_every=state_every)
        self.codec = Codec()
        self.states: list[tuple[float, LoaderState]] = []

    def send(self, msg: Message) -> None:
        arb, data = self.codec.encode(msg)
        self.fc_bus.send(make_frame(arb, data))

    def send_raw(self, arb: int, data: bytes) -> None:
        self.fc_bus.send(make_frame(arb, data))

    def sample(self, t: float) -> list[LoaderState]:
        self.loader.sample(t)
        out = []
        while (frame := self.fc_bus.recv(timeout=0)) is not None:
            msg = self.codec.decode(frame.arbitration_id, bytes(frame.data))
            assert isinstance(msg, LoaderState)
            out.append(msg)
            self.states.append((t, msg))
        return out

    def close(self) -> None:
        self.loader_bus.shutdown()
        self.fc_bus.shutdown()


@pytest.fixture
def rigs() -> Iterator[list[Rig]]:
    made: list[Rig] = []
    yield made
    for r in made:
        r.close()


def legacy_profile(**loader: float) -> Profile:
    prof = load_profile("dms-pitch")
    return prof.replace(loader=dataclasses.replace(prof.loader, **loader))


def engage(rig: Rig, mode: CommandMode = CommandMode.LEGACY, axis: Axis = P) -> None:
    rig.send(ControlCommand(axis, ControlRequest.ENGAGE, mode))


def test_state_frames_every_sample_for_every_axis(rigs: list[Rig]) -> None:
    prof = load_profile("three-axis-1khz")
    rig = Rig(prof, pilot={Axis.ROLL: Step(8.0, 0.0105)})
    rigs.append(rig)
    n = 60
    for i in range(n):
        frames = rig.sample(i * DT)
        assert sorted(f.axis for f in frames) == [Axis.PITCH, Axis.ROLL, Axis.YAW]
    assert len(rig.states) == 3 * n
    assert rig.codec.counter_jumps == 0  # alive counters consecutive
    assert sum(rig.codec.rejected.values()) == 0
    # The frames carry the plant state quantised at the DBC resolution (1e-5 m, 0.05 N).
    last = next(m for _, m in rig.states[-3:] if m.axis is Axis.ROLL)
    truth = rig.loader.axis_state(Axis.ROLL)
    assert last.position_m == pytest.approx(truth.position_m, abs=0.5e-5 + 1e-12)
    assert truth.position_m > 1e-4  # the pilot step moved the (passive) roll stick
    assert rig.loader.axis_state(Axis.YAW).position_m == 0.0


def _closed_form_constant_force(f: float, c: float, m: float, t: float) -> float:
    return f / c * t - f * m / c**2 * (1 - math.exp(-c * t / m))


@pytest.mark.parametrize("at_sample", [False, True], ids=["between-samples", "at-sample"])
def test_legacy_force_is_held_from_the_next_sample(rigs: list[Rig], at_sample: bool) -> None:
    rig = Rig(legacy_profile(fade_in_s=0.0))
    rigs.append(rig)
    engage(rig)
    positions, forces = {}, {}
    for i in range(7):
        if at_sample and i == 3:
            rig.send(ForceCommand(P, -10.0))  # sent at exactly t = 3 T, before sample(3 T)
        (msg,) = rig.sample(i * LDT)
        positions[i] = rig.loader.axis_state(P).position_m
        forces[i] = msg.force_n
        if not at_sample and i == 2:
            rig.send(ForceCommand(P, -10.0))  # arrives between the samples at 2 T and 3 T
    assert positions[3] == 0.0 and forces[2] == 0.0  # not before
    assert forces[3] == pytest.approx(-10.0)  # applied from the 3 ms sample on
    ax = rig.loader.profile.axis(P)
    want = _closed_form_constant_force(10.0, ax.hardware_damping_n_s_per_m, ax.mass_kg, LDT)
    assert positions[4] == pytest.approx(want, rel=1e-9)  # not later: a full sample of force
    want6 = _closed_form_constant_force(10.0, ax.hardware_damping_n_s_per_m, ax.mass_kg, 3 * LDT)
    assert positions[6] == pytest.approx(want6, rel=1e-9)


def test_transport_delay_applies_from_first_sample_after_arrival_plus_delay(
    rigs: list[Rig],
) -> None:
    rig = Rig(legacy_profile(fade_in_s=0.0, transport_delay_s=0.0025))
    rigs.append(rig)
    engage(rig)
    forces = []
    for i in range(9):
        if i == 3:
            rig.send(ForceCommand(P, 12.0))
        (msg,) = rig.sample(i * LDT)
        forces.append(msg.force_n)
    # arrives at the 3 ms sample, 3 + 2.5 = 5.5 ms -> acts from the 6 ms sample
    assert forces[:6] == [0.0] * 6
    assert forces[6] == pytest.approx(12.0)


def run_engaged_legacy(rig: Rig, n_cmd: int, force_n: float) -> list[LoaderState]:
    engage(rig)
    out = []
    for i in range(n_cmd):
        rig.send(ForceCommand(P, force_n))
        out += rig.sample(i * LDT)
    return out


def end_of_transition(rig: Rig) -> float:
    """When the loader's present blend (a transition) is over."""
    d = rig.loader.supervisor(P).drive
    return d.fade_start_s + d.fade_s


def test_watchdog_latches_on_command_timeout_without_force_step(rigs: list[Rig]) -> None:
    lc = load_profile("dms-pitch").loader
    rig = Rig(legacy_profile(fade_in_s=0.05), pilot={P: Step(25.0, 0.0)})
    rigs.append(rig)
    states = run_engaged_legacy(rig, 100, 20.0)
    assert states[-1].engaged and not states[-1].watchdog_latched
    assert states[-1].force_n == pytest.approx(20.0, abs=0.05)
    last_cmd_t = 99 * LDT
    latched_at = None
    forces = [states[-1].force_n]
    i = 100
    while latched_at is None or i * LDT <= end_of_transition(rig) + 10 * LDT:
        (msg,) = rig.sample(i * LDT)
        forces.append(rig.loader.axis_state(P).force_n)
        if msg.watchdog_latched and latched_at is None:
            latched_at = i * LDT
            assert not msg.engaged and not msg.fault
        i += 1
    # the first sample at least watchdog_timeout_s after the last command
    assert latched_at == pytest.approx(
        last_cmd_t + math.ceil(lc.watchdog_timeout_s / LDT - 1e-9) * LDT, abs=1e-9)
    # Continuity: the 20 N held force is blended into the safe spring, no step.
    steps = [abs(b - a) for a, b in itertools.pairwise(forces)]
    assert max(steps) < 1.5
    # ... and it ends on the soft centring spring: force = K_safe x + b_safe v.
    st = rig.loader.axis_state(P)
    assert st.force_n == pytest.approx(
        lc.safe_gradient_n_per_m * st.position_m + lc.safe_damping_n_s_per_m * st.velocity_m_per_s,
        rel=1e-6)


def test_latched_loader_ignores_commands_until_rearm_then_engage(rigs: list[Rig]) -> None:
    rig = Rig(legacy_profile(fade_in_s=0.02))
    rigs.append(rig)
    run_engaged_legacy(rig, 50, 15.0)
    t = 50 * LDT
    while not rig.loader.axis_state(P).watchdog_latched:
        rig.sample(t)
        t += LDT
    while t <= end_of_transition(rig) + 10 * LDT:  # settle on the safe spring
        rig.sample(t)
        t += LDT
    sup = rig.loader.supervisor(P)
    # Commands and engage are ignored while latched.
    engage(rig)
    rig.send(ForceCommand(P, 80.0))
    (msg,) = rig.sample(t)
    t += LDT
    assert msg.watchdog_latched and not msg.engaged
    st = rig.loader.axis_state(P)
    lc = rig.loader.profile.loader
    assert st.force_n == pytest.approx(  # still the safe spring, not the 80 N command
        lc.safe_gradient_n_per_m * st.position_m + lc.safe_damping_n_s_per_m * st.velocity_m_per_s,
        rel=1e-9)
    # the safe spring took over from the 15 N held, and never pushes harder than that
    assert abs(msg.force_n) < 15.0 and sup.ignored == 2
    # Re-arm clears the latch but keeps the safe spring until engage.
    rig.send(ControlCommand(P, ControlRequest.REARM, CommandMode.LEGACY))
    (msg,) = rig.sample(t)
    t += LDT
    assert not msg.watchdog_latched and not msg.engaged
    held = rig.loader.axis_state(P).law_force_n  # the safe spring's force (x != 0)
    rig.send(ForceCommand(P, 30.0))
    engage(rig)
    forces = []
    while not forces or t <= end_of_transition(rig) + 10 * LDT:
        rig.send(ForceCommand(P, 30.0))
        (msg,) = rig.sample(t)
        t += LDT
        forces.append(msg.force_n)
    assert msg.engaged
    # taken over at the force-rate bound: the smoothstep's steepest slope is 150 N/s
    assert rig.loader.supervisor(P).drive.fade_s == pytest.approx(
        1.5 * abs(30.0 - held) / lc.max_force_rate_n_per_s, rel=1e-3)
    assert forces[-1] == pytest.approx(30.0, abs=0.05)
    assert abs(forces[0] - held) < 0.5  # taken over from the safe state, not stepped


def test_watchdog_latches_on_repeated_e2e_failures(rigs: list[Rig]) -> None:
    prof = legacy_profile(fade_in_s=0.0)
    limit = prof.loader.e2e_failure_limit
    rig = Rig(prof)
    rigs.append(rig)
    run_engaged_legacy(rig, 5, 10.0)
    t = 5 * LDT

    def corrupt() -> None:
        arb, data = rig.codec.encode(ForceCommand(P, 10.0))
        rig.send_raw(arb, bytes([data[0] ^ 0x5A]) + data[1:])  # CRC no longer matches

    # limit - 1 bad frames, then a good one: the count is of *consecutive* failures
    for _ in range(limit - 1):
        corrupt()
        rig.sample(t)
        t += LDT
    rig.send(ForceCommand(P, 10.0))
    (msg,) = rig.sample(t)
    t += LDT
    assert not msg.watchdog_latched
    for i in range(limit):
        corrupt()
        (msg,) = rig.sample(t)
        t += LDT
        assert msg.watchdog_latched == (i == limit - 1)
    assert msg.fault and not msg.engaged
    assert rig.loader.rx_errors["crc"] == 2 * limit - 1


def test_gradient_mode_over_the_bus_settles_at_centre_plus_f_over_k(rigs: list[Rig]) -> None:
    prof = load_profile("three-axis-1khz")
    prof = prof.replace(loader=dataclasses.replace(prof.loader, fade_in_s=0.01,
                                                   ideal_continuous=True))
    rig = Rig(prof, pilot={P: Step(12.0, 0.0)})
    rigs.append(rig)
    engage(rig, CommandMode.GRADIENT)
    k, b, x0 = 1500.0, 60.0, 0.004
    rig.send(CentreCommand(P, x0))
    for i in range(800):
        rig.send(GradientCommand(P, k, b, 0.0))
        frames = rig.sample(i * DT)
    pitch = next(f for f in frames if f.axis is P)
    assert pitch.engaged and pitch.mode is CommandMode.GRADIENT
    assert pitch.position_m == pytest.approx(x0 + 12.0 / k, abs=1e-5)
    assert pitch.force_n == pytest.approx(12.0, abs=0.05)
    # roll and yaw got no commands in gradient mode: still passive, no watchdog
    roll = next(f for f in frames if f.axis is Axis.ROLL)
    assert not roll.engaged and not roll.watchdog_latched


def test_gradient_watchdog_latch_has_no_force_step(rigs: list[Rig]) -> None:
    prof = load_profile("three-axis-1khz")
    prof = prof.replace(loader=dataclasses.replace(prof.loader, fade_in_s=0.05))
    rig = Rig(prof, pilot={P: Step(30.0, 0.0)})
    rigs.append(rig)
    engage(rig, CommandMode.GRADIENT)
    for i in range(300):
        rig.send(GradientCommand(P, 2500.0, 80.0, 0.0))
        rig.sample(i * DT)
    before = rig.loader.axis_state(P)
    assert before.force_n == pytest.approx(30.0, rel=1e-3)  # K x balances the pilot
    forces, latched = [before.force_n], []
    i = 300
    while True not in latched or i * DT <= end_of_transition(rig) + 10 * DT:
        frames = rig.sample(i * DT)
        forces.append(rig.loader.axis_state(P).force_n)
        latched.append(next(f for f in frames if f.axis is P).watchdog_latched)
        i += 1
    assert latched.index(True) == 99  # first sample 0.1 s after the last command
    assert max(abs(b - a) for a, b in itertools.pairwise(forces)) < 0.5  # vs 30 N held
    # ends on the soft safe spring: the 30 N pilot pushes the stick out towards 30 / 300 m
    st = rig.loader.axis_state(P)
    lc = prof.loader
    assert st.force_n == pytest.approx(
        lc.safe_gradient_n_per_m * st.position_m + lc.safe_damping_n_s_per_m * st.velocity_m_per_s,
        rel=1e-9)
    assert before.position_m < st.position_m < 30.0 / lc.safe_gradient_n_per_m
    assert st.velocity_m_per_s > 0
