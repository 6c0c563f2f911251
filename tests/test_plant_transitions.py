"""The loader's transitions (issue 18): engage into a held stick, a latch under a hand,
DISENGAGE by fading and refused under load, and the gradient-mode force-rate rule.

A real :class:`VirtualLoader` on the in-process python-can bus, the feel computer's
side played by this module with encoded frames (:class:`loader_rt.codec.Codec`) and
the real feel law (:func:`loader_rt.feel.computer.step`), a pilot force from
:mod:`loader_rt.plant.pilot`. The bounds come from closed forms: a smoothstep of an
offset ``F`` over ``D`` moves at most ``1.5 F / D`` (``loader_rt.transition``), so
a transition that lasts :func:`~loader_rt.transition.smoothstep_s` moves the force at
most the transition rate; a spring centre travelling at ``rate / K`` is followed by a
held stick no faster.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterator
from typing import NamedTuple

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, Profile, load_profile
from loader_rt.feel.computer import FeelParams, FeelState, step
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
from loader_rt.plant.dynamics import PASSIVE, Law, PilotForce
from loader_rt.plant.node import VirtualLoader
from loader_rt.plant.pilot import Step
from loader_rt.plant.supervisor import QUANTISATION_ALLOWANCE_N, AxisSupervisor, take_over
from loader_rt.transition import SOFT_SPRING_FLOOR, smoothstep_s, transition_rate_n_per_s

P = Axis.PITCH
GRADIENT, LEGACY = CommandMode.GRADIENT, CommandMode.LEGACY
ENGAGE, DISENGAGE, NONE, REARM = (ControlRequest.ENGAGE, ControlRequest.DISENGAGE,
                                  ControlRequest.NONE, ControlRequest.REARM)
DMS = load_profile("dms-pitch").replace(mode=GRADIENT)
LC = DMS.loader
AX = DMS.axis(P)
DT = LC.sample_period_s  # 1/1024 s
PER_FRAME = round(DMS.period_s / DT)  # 32 loader samples per feel-computer frame
_ids = itertools.count()


class Sample(NamedTuple):
    t_s: float
    x_m: float
    v_m_per_s: float
    law_n: float
    """Law force rendered (limited), without the end stop."""
    force_n: float
    """Law plus end-stop force."""
    engaged: bool
    latched: bool


class Bench:
    """The feel-computer end of an in-process bus, the virtual loader on the other."""

    def __init__(self, profile: Profile, pilot: PilotForce, *, lean: bool = True) -> None:
        cfg = BusConfig(interface="loader-rt-inproc", channel=f"transitions-{next(_ids)}")
        self.host_bus, self.loader_bus = open_bus(cfg), open_bus(cfg)
        self.codec = Codec()
        self.loader = VirtualLoader(profile, self.loader_bus, pilot={P: pilot}, lean=lean)
        self.sup = self.loader.supervisor(P)
        self.i = 0
        self.state: LoaderState | None = None
        """The latest LoaderState the host read."""
        self.samples: list[Sample] = []
        self.feel = FeelParams.from_axis(profile.axis(P), profile.period_s)

    def send(self, *msgs: Message) -> None:
        for msg in msgs:
            arb, data = self.codec.encode(msg)
            self.host_bus.send(make_frame(arb, data))

    @property
    def t_s(self) -> float:
        return self.i * DT

    def run(self, seconds: float, host: Callable[[Bench], None] | None = None) -> list[Sample]:
        """Loader samples for ``seconds``; ``host`` is called at every frame instant."""
        out = []
        for _ in range(round(seconds / DT)):
            if host is not None and self.i % PER_FRAME == 0:
                host(self)
            self.loader.sample(self.t_s)
            while (frame := self.host_bus.recv(timeout=0)) is not None:
                msg = self.codec.decode(frame.arbitration_id, bytes(frame.data))
                if isinstance(msg, LoaderState):
                    self.state = msg
            st = self.loader.axis_state(P)
            out.append(Sample(self.t_s, st.position_m, st.velocity_m_per_s, st.law_force_n,
                              st.force_n, st.engaged, st.watchdog_latched))
            self.i += 1
        self.samples += out
        return out

    def feel_law(self) -> tuple[GradientCommand, CentreCommand]:
        """The feel computer's gradient law at the last state read (dms-pitch: K, b = 0)."""
        x, v = (self.state.position_m, self.state.velocity_m_per_s) if self.state else (0, 0)
        _, out = step(self.feel, FeelState(), x, v)
        return (GradientCommand(P, out.gradient_n_per_m, out.damping_n_s_per_m,
                                out.offset_force_n),
                CentreCommand(P, out.centre_m))

    def close(self) -> None:
        self.host_bus.shutdown()
        self.loader_bus.shutdown()


@pytest.fixture
def benches() -> Iterator[list[Bench]]:
    made: list[Bench] = []
    yield made
    for b in made:
        b.close()


def full_law_host(bench: Bench) -> None:
    """A host that sends the full feel law every frame (no take-over of its own)."""
    bench.send(*bench.feel_law())


def steps(samples: list[Sample], field: str) -> list[float]:
    return [abs(getattr(b, field) - getattr(a, field)) for a, b in itertools.pairwise(samples)]


def transition_part_n(samples: list[Sample], law: Law) -> list[float]:
    """The rendered law force minus ``law`` at the same stick state: a transition's own
    part (its offset, decaying), without the law's response to the stick's motion."""
    return [s.law_n - law.value_n(s.x_m, s.v_m_per_s, 0.0) for s in samples]


def law_rate_bound_n(rate_n_per_s: float) -> float:
    """The largest law-force change between two samples a transition at ``rate`` allows."""
    return rate_n_per_s * DT * 1.01 + 0.1


K = AX.gradient_n_per_m  # 1751.26 N/m: 262.7 N at the 0.15 m stop
STICK_SPEED_MAX = LC.centring_speed_m_per_s * 1.1 + 0.005


# --------------------------------------------------------------------------- engage


def _held_at_stop(bench: Bench) -> None:
    """Passive loader, 20 N pilot: the stick runs into its stop and stays there."""
    bench.run(2.0)
    assert bench.samples[-1].x_m > AX.travel_m and abs(bench.samples[-1].v_m_per_s) < 1e-6


def _engage_first(bench: Bench) -> None:
    _held_at_stop(bench)
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))


def _engage_after_rearm(bench: Bench) -> None:
    _held_at_stop(bench)
    arb, data = bench.codec.encode(LoaderState(P, 0.0, 0.0, 0.0, False, GRADIENT, False, False))
    bench.host_bus.send(make_frame(arb, data))  # a second sender: the loader latches
    bench.run(0.1)
    assert bench.sup.latched
    bench.run(bench.sup.drive.fade_s)  # the safe spring's own take-over
    bench.send(ControlCommand(P, REARM, GRADIENT))
    bench.run(4 * DT)
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))


def _mode_switch(bench: Bench) -> None:
    _held_at_stop(bench)
    bench.send(ControlCommand(P, ENGAGE, LEGACY))
    bench.run(0.3, lambda b: b.send(ForceCommand(P, 0.0)))  # engaged, legacy, 0 N
    bench.send(*bench.feel_law(), ControlCommand(P, NONE, GRADIENT))


@pytest.mark.parametrize("lead_in", [_engage_first, _engage_after_rearm, _mode_switch],
                         ids=["first-engage", "after-rearm", "mode-switch"])
def test_engage_into_a_held_stick_ramps_the_full_law_in(
        benches: list[Bench], lead_in: Callable[[Bench], None]) -> None:
    """Pilot holds 20 N, the host sends the full law (262 N at the stop) at once: the
    loader ramps it in at <= 150 N/s, the centre travels at <= rate / K, never a step."""
    bench = Bench(DMS, Step(20.0, 0.0))
    benches.append(bench)
    lead_in(bench)
    before = bench.samples[-1]
    first = bench.run(DT)  # the sample that applies the commands
    d = bench.sup.drive
    assert bench.sup.engaged and bench.sup.mode is GRADIENT
    # closed form of the take-over: offset = law rendered - K x, over 1.5 |offset| / rate
    offset = first[0].law_n - K * first[0].x_m  # (the state the commands met; b = 0)
    rate = transition_rate_n_per_s(K, LC.max_force_rate_n_per_s, LC.centring_speed_m_per_s)
    assert rate == pytest.approx(150.0)
    assert d.fade_s == pytest.approx(max(LC.fade_in_s, 1.5 * abs(offset) / rate), rel=1e-4)
    assert abs(first[0].law_n - before.law_n) < 0.2  # no step
    run = bench.run(d.fade_s + 1.0, full_law_host)
    trace = [before, *first, *run]
    assert max(steps(trace, "law_n")) <= law_rate_bound_n(LC.max_force_rate_n_per_s)
    assert max(abs(s.v_m_per_s) for s in trace) <= STICK_SPEED_MAX
    assert max(abs(s.force_n) for s in trace) <= 45.0
    assert bench.sup.implausible == 0  # the host's refreshes during the blend are no step
    # ends on the feel law: the spring holds the 20 N pilot at 20 / K
    end = run[-1]
    assert end.x_m == pytest.approx(20.0 / K, abs=1e-4)
    assert end.law_n == pytest.approx(20.0, abs=0.1)


def test_the_whole_lead_in_is_bounded_too(benches: list[Bench]) -> None:
    """The latch of the after-rearm scenario (the safe spring takes over at the stop)
    keeps the same bounds: its rate is min(150, 300 N/m x 0.1 m/s) = 30 N/s."""
    bench = Bench(DMS, Step(20.0, 0.0))
    benches.append(bench)
    _engage_after_rearm(bench)
    start = next(i for i, s in enumerate(bench.samples) if s.latched)
    trace = bench.samples[start - 1:]
    safe_rate = transition_rate_n_per_s(LC.safe_gradient_n_per_m, LC.max_force_rate_n_per_s,
                                        LC.centring_speed_m_per_s)
    assert safe_rate == pytest.approx(30.0)
    own = LC.safe_gradient_n_per_m * STICK_SPEED_MAX  # the spring's own response to motion
    assert max(steps(trace, "law_n")) <= law_rate_bound_n(safe_rate + own)
    assert max(abs(s.v_m_per_s) for s in trace) <= STICK_SPEED_MAX
    assert max(abs(s.force_n) for s in trace) <= 45.0


def test_the_lean_paths_render_a_transition_bit_for_bit(benches: list[Bench]) -> None:
    traces = []
    for lean in (True, False):
        bench = Bench(DMS, Step(20.0, 0.0), lean=lean)
        benches.append(bench)
        _engage_first(bench)
        bench.run(1.0, full_law_host)
        traces.append(repr(bench.samples))
    assert traces[0] == traces[1]


# --------------------------------------------------------------------------- latch


def _engaged_under_hand(bench: Bench) -> None:
    """Engaged on the full feel law at the centre, then a 100 N hand: x = 100 / K."""
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))
    bench.run(1.5, full_law_host)
    assert bench.samples[-1].law_n == pytest.approx(100.0, abs=0.5)


def _silence(bench: Bench) -> None:
    bench.run(LC.watchdog_timeout_s + 0.01)


def _foreign(bench: Bench) -> None:
    arb, data = bench.codec.encode(LoaderState(P, 0.0, 0.0, 0.0, True, GRADIENT, False, False))
    bench.host_bus.send(make_frame(arb, data))
    bench.run(DT)


def _implausible(bench: Bench) -> None:
    for _ in range(LC.implausible_limit):  # K beyond max_gradient_n_per_m
        bench.send(GradientCommand(P, LC.max_gradient_n_per_m + 1000.0, 0.0, 0.0))
        bench.run(DT)


@pytest.mark.parametrize("cause", [_silence, _foreign, _implausible],
                         ids=["watchdog", "second-sender", "implausible"])
def test_latch_under_a_hand_holds_the_stick_and_moves_the_centre(
        benches: list[Bench], cause: Callable[[Bench], None]) -> None:
    bench = Bench(DMS, Step(100.0, 0.5))
    benches.append(bench)
    _engaged_under_hand(bench)
    before = bench.samples[-1]
    cause(bench)
    sup = bench.sup
    assert sup.latched and not sup.engaged, sup.latch_reason
    d = sup.drive
    assert d.target == Law.spring(LC.safe_gradient_n_per_m, LC.safe_damping_n_s_per_m)
    at = next(i for i, s in enumerate(bench.samples) if s.latched)
    # the safe spring held where the stick is: offset 100 N - K_safe x; 30 N/s
    ks = LC.safe_gradient_n_per_m
    held = bench.samples[at - 1]
    offset = held.law_n - (ks * held.x_m + LC.safe_damping_n_s_per_m * held.v_m_per_s)
    rate = transition_rate_n_per_s(ks, LC.max_force_rate_n_per_s, LC.centring_speed_m_per_s)
    assert d.fade_s == pytest.approx(max(LC.latch_fade_s, 1.5 * abs(offset) / rate), rel=1e-3)
    assert d.fade_s > 2.0  # not fade_in_s (0.2 s): 83 N at 30 N/s
    trace = [before, *bench.samples[at - 1:], *bench.run(d.fade_s + 1.0)]
    assert abs(bench.samples[at].law_n - bench.samples[at - 1].law_n) <= 1.0  # continuous
    # the offset decays at <= 30 N/s (the spring's own response to the stick comes on top:
    # its damping when the stick meets the stop)
    part = transition_part_n(trace[2:], d.target)
    assert part[0] == pytest.approx(offset, abs=0.2)
    assert max(abs(q - p) for p, q in itertools.pairwise(part)) <= law_rate_bound_n(rate)
    assert max(abs(s.v_m_per_s) for s in trace) <= STICK_SPEED_MAX
    assert max(abs(s.force_n) for s in trace) <= 130.0  # law + end stop
    assert trace[-1].x_m > AX.travel_m  # the soft spring lets the hand reach the stop


# --------------------------------------------------------------------------- disengage


def test_disengage_under_load_is_refused_and_counted(benches: list[Bench]) -> None:
    bench = Bench(DMS, Step(100.0, 0.5))
    benches.append(bench)
    _engaged_under_hand(bench)
    sup = bench.sup
    drive = sup.drive
    bench.send(ControlCommand(P, DISENGAGE, GRADIENT))
    (s,) = bench.run(DT)
    assert s.engaged and sup.drive is drive and sup.implausible == 1
    assert "DISENGAGE under +100" in sup.last_implausible
    assert s.law_n == pytest.approx(100.0, abs=0.5)
    # implausible_limit in a row (a forger's burst) latch the fault, bounded as above
    for _ in range(LC.implausible_limit - 1):
        bench.send(ControlCommand(P, DISENGAGE, GRADIENT))
        bench.run(DT)
    assert sup.latched and sup.fault and "DISENGAGE" in sup.latch_reason
    trace = bench.samples[-LC.implausible_limit - 1:] + bench.run(sup.drive.fade_s)
    assert max(steps(trace[:LC.implausible_limit + 2], "law_n")) <= 1.0  # no step
    part = transition_part_n(trace[LC.implausible_limit:], sup.drive.target)
    rate = transition_rate_n_per_s(LC.safe_gradient_n_per_m, LC.max_force_rate_n_per_s,
                                   LC.centring_speed_m_per_s)
    assert max(abs(q - p) for p, q in itertools.pairwise(part)) <= law_rate_bound_n(rate)
    assert max(abs(s.v_m_per_s) for s in trace) <= STICK_SPEED_MAX
    assert max(abs(s.force_n) for s in trace) <= 130.0


def test_disengage_at_low_force_fades_out(benches: list[Bench]) -> None:
    """8 N held (below the 10 N limit): engaged False at once, then the smoothstep from
    8 N to 0 over disengage_fade_s (its steepest slope 1.5 x 8 / 0.5 = 24 N/s)."""
    bench = Bench(DMS, Step(8.0, 0.5))
    benches.append(bench)
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))
    bench.run(1.5, full_law_host)
    f0 = bench.samples[-1].law_n
    assert f0 == pytest.approx(8.0, abs=0.1)
    bench.send(ControlCommand(P, DISENGAGE, GRADIENT))
    run = bench.run(LC.disengage_fade_s + 0.2)  # no commands: the watchdog is stopped
    assert not any(s.engaged or s.latched for s in run)
    d = bench.sup.drive
    assert d.target == PASSIVE and d.fade_s == pytest.approx(LC.disengage_fade_s)
    slope = 1.5 * abs(f0) / LC.disengage_fade_s
    assert max(steps([bench.samples[-len(run) - 1], *run], "law_n")) <= slope * DT * 1.01 + 1e-3
    # the closed form: F0 (1 - smoothstep) of the time since the DISENGAGE sample
    t0 = run[0].t_s
    for s in run:
        u = min(1.0, (s.t_s - t0) / LC.disengage_fade_s)
        assert s.law_n == pytest.approx(run[0].law_n * (1 - u * u * (3 - 2 * u)), abs=1e-6)
    assert run[-1].law_n == 0.0  # passive: the stored feel law is not rendered


def test_engage_during_the_disengage_ramp_takes_over_from_it(benches: list[Bench]) -> None:
    bench = Bench(DMS, Step(8.0, 0.5))
    benches.append(bench)
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))
    bench.run(1.5, full_law_host)
    bench.send(ControlCommand(P, DISENGAGE, GRADIENT))
    bench.run(0.2)
    drive = bench.sup.drive
    bench.send(ControlCommand(P, DISENGAGE, GRADIENT))  # repeated: the ramp goes on
    bench.run(DT)
    assert bench.sup.drive is drive
    before = bench.samples[-1]
    assert 0.5 < before.law_n < 7.5  # mid-ramp
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))
    run = bench.run(2.0, full_law_host)
    assert abs(run[0].law_n - before.law_n) < 0.1
    assert max(steps([before, *run], "law_n")) <= law_rate_bound_n(LC.max_force_rate_n_per_s)
    assert run[-1].law_n == pytest.approx(8.0, abs=0.1)


# --------------------------------------------------------------------------- force rate


def _engaged_at(x_target_m: float, bench: Bench) -> None:
    """Engaged on the feel law with a pilot holding the stick at ``x_target_m``."""
    bench.send(*bench.feel_law(), ControlCommand(P, ENGAGE, GRADIENT))
    bench.run(2.0, full_law_host)
    assert bench.samples[-1].x_m == pytest.approx(x_target_m, abs=1e-4)


def test_a_gradient_host_that_steps_the_force_is_refused(benches: list[Bench]) -> None:
    x = 0.05
    bench = Bench(DMS, Step(K * x, 0.2))
    benches.append(bench)
    _engaged_at(x, bench)
    sup = bench.sup
    # K 1751 -> 3000 N/m at 5 cm: a 62 N step, beyond 150 N/s x 1/32 s + 2 N = 6.7 N
    bench.send(GradientCommand(P, 3000.0, 0.0, 0.0))
    bench.run(PER_FRAME * DT)
    assert sup.implausible == 1 and sup.drive.target.gradient_n_per_m == pytest.approx(K, 1e-3)
    assert "force step +62" in sup.last_implausible
    # a centre step of 2 cm: 35 N, refused too
    bench.send(CentreCommand(P, -0.02))
    bench.run(DT)
    assert sup.implausible == 2 and sup.centre_m == 0.0
    assert not sup.latched  # (a genuine command in between resets the run)


def test_a_gradient_host_that_ramps_within_the_rate_is_accepted(benches: list[Bench]) -> None:
    x = 0.05
    bench = Bench(DMS, Step(K * x, 0.2))
    benches.append(bench)
    _engaged_at(x, bench)
    sup = bench.sup
    dk = 0.9 * LC.max_force_rate_n_per_s * DMS.period_s / x  # 90 % of the rate, per frame
    k_sent = [K]

    def ramp(b: Bench) -> None:
        k_sent.append(min(3000.0, k_sent[-1] + dk))
        b.send(GradientCommand(P, k_sent[-1], 0.0, 0.0), CentreCommand(P, 0.0))

    run = bench.run(1.2, ramp)
    assert sup.implausible == 0 and k_sent[-1] == 3000.0
    assert sup.drive.target.gradient_n_per_m == pytest.approx(3000.0, rel=1e-4)
    # the stick gives way under the stiffening spring no faster than the rate allows
    assert max(steps(run, "law_n")) <= law_rate_bound_n(LC.max_force_rate_n_per_s) + 6.0


# --------------------------------------------------------------------------- supervisor


def _sup(mode: CommandMode = GRADIENT) -> AxisSupervisor:
    return AxisSupervisor(LC, mode, axis=AX)


def test_force_rate_rule_at_its_closed_form_bound() -> None:
    """Accepted just below ``rate dt + 2 N + |dK| |v| 2 dt``, refused just above."""
    v = 0.2
    for dt, dk in ((1 / 32, 0.0), (1 / 32, 400.0), (0.05, 100.0), (0.5, 0.0)):
        for over in (-0.01, 0.01):
            sup = _sup()
            sup.command(GradientCommand(P, 1000.0, 0.0, 0.0), 0.0, 0.0)
            sup.command(ControlCommand(P, ENGAGE, GRADIENT), 0.0, 0.0)
            dt_eff = min(dt, LC.watchdog_timeout_s)
            bound = (LC.max_force_rate_n_per_s * dt_eff + QUANTISATION_ALLOWANCE_N
                     + dk * v * 2 * dt_eff)
            x = 0.02
            # the new law's F_ff chosen for a step of bound + over at (x, v)
            ff = bound + over - dk * x
            sup.command(GradientCommand(P, 1000.0 + dk, 0.0, ff), dt, 20.0, x, v)
            assert (sup.implausible == 1) == (over > 0), (dt, dk, over, sup.last_implausible)


def test_refresh_during_a_blend_is_no_step_and_a_centre_step_is() -> None:
    sup = _sup()
    sup.command(GradientCommand(P, K, 0.0, 0.0), 0.0, 0.0)
    sup.command(ControlCommand(P, ENGAGE, GRADIENT), 0.0, 0.0, 0.15, 0.0)  # 262 N to blend
    assert sup.drive.fade_s > 2.0
    for i in range(1, 20):  # the same law every frame, mid-blend: accepted
        sup.command(GradientCommand(P, K, 0.0, 0.0), i / 32, 5.0 * i, 0.15, 0.0)
    assert sup.implausible == 0
    sup.command(CentreCommand(P, 0.009), 20 / 32, 100.0, 0.15, 0.0)  # 15.8 N, 0.1 s: ok
    assert sup.implausible == 0 and sup.centre_m == 0.009
    sup.command(CentreCommand(P, 0.018), 21 / 32, 100.0, 0.15, 0.0)  # 15.8 N in 1/32 s
    assert sup.implausible == 1 and sup.centre_m == 0.009


def test_legacy_force_commands_keep_the_step_limit() -> None:
    sup = _sup(LEGACY)
    sup.command(ControlCommand(P, ENGAGE, LEGACY), 0.0, 0.0)
    sup.command(ForceCommand(P, LC.command_step_limit_n - 1.0), 0.001, 0.0)
    assert sup.implausible == 0
    sup.command(ForceCommand(P, 0.0), 0.002, LC.command_step_limit_n + 50.0)
    assert sup.implausible == 1 and "force step" in sup.last_implausible


def test_disengage_of_a_passive_loader_and_after_rearm() -> None:
    sup = _sup()
    sup.command(ControlCommand(P, DISENGAGE, GRADIENT), 0.0, 0.0)
    assert sup.drive.target == PASSIVE and sup.implausible == 0
    # after a latch and REARM the safe spring stays: a DISENGAGE under it is refused too
    sup.foreign_sender(0.1, 0.0, "test", 0.1, 0.0)
    sup.command(ControlCommand(P, REARM, GRADIENT), 5.0, 30.0)
    sup.command(ControlCommand(P, DISENGAGE, GRADIENT), 5.1, 30.0, 0.1, 0.0)
    assert sup.implausible == 1 and sup.drive.target.gradient_n_per_m == LC.safe_gradient_n_per_m
    sup.command(ControlCommand(P, DISENGAGE, GRADIENT), 5.2, 4.0, 0.013, 0.0)
    assert sup.drive.target == PASSIVE and sup.drive.start == Law.force(4.0)
    assert sup.drive.fade_s == LC.disengage_fade_s


def test_latch_fade_is_its_own_setting() -> None:
    lc = dataclasses.replace(LC, fade_in_s=0.0, latch_fade_s=1.5)
    sup = AxisSupervisor(lc, GRADIENT, axis=AX)
    sup.foreign_sender(0.0, 0.0, "test", 0.0, 0.0)
    assert sup.drive.fade_s == 1.5
    lc0 = dataclasses.replace(LC, fade_in_s=1.0, latch_fade_s=0.0)
    sup = AxisSupervisor(lc0, GRADIENT, axis=AX)
    sup.foreign_sender(0.0, 0.0, "test", 0.0, 0.0)
    assert sup.drive.fade_s == 0.2  # the small default, not fade_in_s


# --------------------------------------------------------------------------- take_over

_FORCE = st.floats(-500.0, 500.0)
_POS = st.floats(-0.2, 0.2)
_VEL = st.floats(-2.0, 2.0)


# K: 0 or at least the DBC's resolution (0.05 N/m) up to its range
@given(force_now=_FORCE, x=_POS, v=_VEL,
       k=st.sampled_from([0.0, 0.05, 300.0]) | st.floats(0.05, 25000),
       b=st.sampled_from([0.0]) | st.floats(0.0, 2500.0), centre=st.floats(-0.15, 0.15),
       ff=st.floats(-300.0, 300.0), dead_band=st.booleans(), x_other=_POS,
       min_s=st.sampled_from([0.0, 0.2, 0.5]))
@example(force_now=0.0, x=0.15, v=0.0, k=1751.26, b=0.0, centre=0.0, ff=0.0, dead_band=False,
         x_other=0.0, min_s=0.2)
@example(force_now=5e-324, x=0.0, v=0.0, k=0.0, b=0.0, centre=0.0, ff=0.0, dead_band=False,
         x_other=0.0, min_s=0.0)
@example(force_now=0.0, x=0.0, v=0.0, k=0.05, b=0.0, centre=0.0, ff=400.0, dead_band=True,
         x_other=0.1, min_s=0.0)
def test_take_over_starts_at_the_force_now_and_keeps_the_rate(
        force_now: float, x: float, v: float, k: float, b: float, centre: float, ff: float,
        dead_band: bool, x_other: float, min_s: float) -> None:
    dbm = 0.002
    target = Law(k, b, centre, ff, dead_band)
    rate = transition_rate_n_per_s(k, LC.max_force_rate_n_per_s, LC.centring_speed_m_per_s)
    t0 = 3.0
    d = take_over(target, t0, force_now, x, v, dead_band_m=dbm,
                  max_force_rate_n_per_s=LC.max_force_rate_n_per_s,
                  centring_speed_m_per_s=LC.centring_speed_m_per_s, min_s=min_s)

    def value(t: float, at_x: float = x) -> float:
        kk, cc, f = d.coefficients(at_x, t, dbm)
        return kk * at_x + cc * v + f

    scale = 1e-9 * (1.0 + abs(force_now) + abs(ff) + k * 0.5 + b * 2.0)
    assert value(t0) == pytest.approx(force_now, abs=scale)  # the first sample: no step
    offset = force_now - target.value_n(x, v, dbm)
    assert d.fade_s == smoothstep_s(offset, rate, min_s)
    n = 400
    h = max(d.fade_s, 1e-3) / n
    vals = [value(t0 + i * h) for i in range(n + 2)]
    assert max(abs(q - p) for p, q in itertools.pairwise(vals)) <= rate * h * (1 + 1e-6) + scale
    assert vals[-1] == pytest.approx(target.value_n(x, v, dbm), abs=scale)
    # anywhere else the blend is the target with the same decaying offset (the centre
    # travels): target(x') + (1 - a) offset
    for t in (t0 + 0.3 * d.fade_s, t0 + 0.7 * d.fade_s):
        want = target.value_n(x_other, v, dbm) + (1.0 - d.alpha(t)) * offset
        assert value(t, x_other) == pytest.approx(want, abs=scale + 1e-9 * abs(offset))
    if math.isfinite(d.fade_s) and d.fade_s > 0:
        assert rate * d.fade_s >= 1.5 * abs(offset) * (1 - 1e-12)


def test_take_over_of_a_denormal_gradient_is_no_step() -> None:
    """``K * centring_speed`` underflows to 0: the soft-spring floor of the force rate
    (``loader_rt.transition.SOFT_SPRING_FLOOR``) still bounds the blend."""
    d = take_over(Law(5e-324, 0.0, 0.0, 1.0), 0.0, 0.0, 0.0, 0.0, dead_band_m=0.0,
                  max_force_rate_n_per_s=150.0, centring_speed_m_per_s=0.1, min_s=0.0)
    assert d.fade_s == pytest.approx(1.5 * 1.0 / (SOFT_SPRING_FLOOR * 150.0))
