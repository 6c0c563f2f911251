"""The loader's word, checked (``loader_rt.runtime.word``): detections from closed-form
streams, and no false alarm on any sampled motion a real stick can make."""

from __future__ import annotations

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from loader_rt.codec import Codec
from loader_rt.feel.supervision import StateCheck
from loader_rt.messages import Axis, CommandMode, FeelConfig, LoaderState
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.word import FORCE_RUN, FROZEN_RUN, WINDOW, StateWord
from loader_rt.testing.faults import Fault, run_in_process

T = 1 / 32
P = Axis.PITCH


def _word(period: float = T) -> StateWord:
    return StateWord(period, period, lambda x: 0.0, frame_period_s=period)


def _state(x: float, v: float, f: float = 0.0) -> LoaderState:
    return LoaderState(P, round(x, 5), round(v, 4), round(f, 2), True, CommandMode.LEGACY,
                       False, False)


def test_a_stuck_position_with_live_velocity_is_inconsistent_within_the_window() -> None:
    w = _word()
    checks = []
    for k in range(12):
        w.state(_state(0.01, 0.1 + 0.001 * k), k * T, [], rendering=False)  # live velocity
        checks.append(w.check)
    first = checks.index(StateCheck.INCONSISTENT)
    assert first == WINDOW  # the first full window
    assert checks[:first] == [None] * first
    assert "position moved +0.00 mm" in w.detail


def test_a_stuck_velocity_with_a_moving_position_is_inconsistent() -> None:
    w = _word()
    for k in range(WINDOW + 1):
        w.state(_state(0.002 * k, 0.0), k * T, [], rendering=False)
    assert w.check is StateCheck.INCONSISTENT


@settings(max_examples=300)
@given(amplitude_m=st.floats(1e-4, 0.15), nyquist_fraction=st.floats(0.001, 0.95),
       phase=st.floats(0.0, 2 * math.pi), period=st.sampled_from([1 / 16, 1 / 32, 0.004, 1e-3]),
       decay=st.floats(0.0, 20.0))
@example(amplitude_m=0.0114, nyquist_fraction=20.97 / (16 * math.pi), phase=0.0,
         period=1 / 16, decay=4.0)  # the T = 1/16 s legacy step that the trapezoid rule failed
def test_no_false_alarm_on_any_sampled_damped_oscillation(amplitude_m: float,
                                                          nyquist_fraction: float, phase: float,
                                                          period: float, decay: float) -> None:
    """x = A e^{-d t} sin(w t + p), v its derivative, quantised as the DBC, at any
    frequency the state stream resolves (below its Nyquist rate: coarsely sampled too, a
    trapezoid cannot follow it and the rules must not care). Above the Nyquist rate the
    samples alias to anything, a frozen or stuck stream included: the checks assume the
    loader reports at least twice per period of the stick's fastest motion."""
    omega = nyquist_fraction * math.pi / period
    w = _word(period)
    for k in range(200):
        t = k * period
        e = math.exp(-decay * t)
        x = amplitude_m * e * math.sin(omega * t + phase)
        v = amplitude_m * e * (omega * math.cos(omega * t + phase)
                               - decay * math.sin(omega * t + phase))
        w.state(_state(x, v), t, [(0.0, 0.0, 0.0)], rendering=False)
        assert w.check is None, (k, w.detail)


def test_frozen_while_moving_is_caught_at_rest_it_is_not() -> None:
    w = _word()
    frozen = _state(0.01, 0.05, 17.5)
    seen = []
    for k in range(6):
        w.state(frozen, k * T, [(0.0, 0.0, 17.5)], rendering=False)
        seen.append(w.check)
    assert seen.index(StateCheck.FROZEN) == FROZEN_RUN - 1
    # a stick at rest held by a constant command: indistinguishable, not flagged
    rest = _word()
    for k in range(20):
        rest.state(_state(0.01, 0.0, 17.5), k * T, [(0.0, 0.0, 17.5)], rendering=True)
        assert rest.check is None
    # at rest, but the commands sent move: a live loader would follow them
    moving_law = _word()
    checks = []
    for k in range(6):
        moving_law.state(_state(0.01, 0.0, 17.5), k * T, [(0.0, 0.0, 17.5 + 2.0 * k)],
                         rendering=False)
        checks.append(moving_law.check)
    assert StateCheck.FROZEN in checks


def test_force_off_the_laws_sent_is_a_fault_after_a_run_end_stop_included() -> None:
    stop = StateWord(T, T, lambda x: 1e5 * (x - 0.15) if x > 0.15 else 0.0, frame_period_s=T)
    law = (1751.0, 0.0, 0.0)
    # at the stop: the reported force carries the stop's too, and matches
    x = 0.1502
    stop.state(_state(x, 0.0, 1751.0 * x + 1e5 * (x - 0.15)), 0.0, [law], rendering=True)
    assert stop.check is None
    w = _word()
    checks = []
    for k in range(5):
        w.state(_state(0.01 + 1e-3 * k, 0.032, 60.0), k * T, [law], rendering=True)
        checks.append(w.check)
    assert checks.index(StateCheck.FORCE) == FORCE_RUN - 1
    assert "commanded" in w.detail
    # not while the loader is not rendering our law (a fade of its own, disengaged)
    idle = _word()
    for k in range(5):
        idle.state(_state(0.01 + 1e-3 * k, 0.032, 60.0), k * T, [law], rendering=False)
        assert idle.check is None


def test_the_state_id_rate() -> None:
    w = StateWord(T, T / 8, lambda x: 0.0, frame_period_s=T)
    for k in range(400):  # the loader's 256 Hz, stamped
        w.frame(k * T / 8)
        assert w.rate_check is None
    for k in range(400, 800):  # a second stream at the same rate, interleaved
        w.frame(k * T / 8)
        w.frame(k * T / 8 + T / 16)
    assert w.rate_check is StateCheck.OVERRATE and w.verdict[0] is StateCheck.OVERRATE
    # unstamped (read by the frame): eight a frame is the declared rate
    u = StateWord(T, T / 8, lambda x: 0.0, frame_period_s=T)
    for k in range(50):
        for _ in range(8):
            u.frame(k * T)
        assert u.rate_check is None


def test_a_foreign_feelconfig_is_counted_and_an_event() -> None:
    """FeelConfig is owned like the other ids: a frame on it from another node is a
    second sender (the loop counts it and says so)."""

    def forge(run, t):  # type: ignore[no-untyped-def]
        if abs(t - 2.0) < 1e-9:
            run.injector.send(FeelConfig(4 * T, CommandMode.LEGACY, True, False, False, 4 * T))

    run = run_in_process(Fault("foreign FeelConfig", "", forge, lambda r: ("", True),
                               duration_s=3.0, cross_process=False))
    loop = run.loop
    assert loop is not None
    assert loop.rx_errors["foreign"] == 1
    ev = loop.events.first(LoopEventKind.FOREIGN_TIMING)
    assert ev is not None and ev.t_s >= 2.0
    assert f"0x{Codec().frame_id(FeelConfig):x}" in ev.detail
    assert run.phases[-1][1].value == "running"  # a broadcast, not an axis: no fault

