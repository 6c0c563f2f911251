"""The supervision state machine as a table: every phase x every input class.

Each row is (phase the axis is in, what the loop saw this frame) -> (next phase,
law streamed, control request sent, events). The defects found in the first
version (issue 8) are rows with ids ``defect-*``: each fails on the old
``FeelLoop._supervise`` behaviour and passes here.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from loader_rt.config import load_profile
from loader_rt.feel.supervision import (
    AxisSupervision,
    Decision,
    EventKind,
    Evidence,
    Inputs,
    Law,
    Phase,
    StateCheck,
    SupervisionConfig,
    initial,
    supervise,
)
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState

NOW = 10.0
CFG = SupervisionConfig(period_s=0.03125, fade_out_s=0.5, engage_timeout_s=0.5,
                        engage_retry_s=0.1, mode_confirm_s=0.2, recover_hold_s=1.0,
                        rearm_attempts=3, rearm_backoff=2.0)
LEG, GRAD = CommandMode.LEGACY, CommandMode.GRADIENT
E = EventKind
ENGAGE, REARM, DISENGAGE, NONE = (ControlRequest.ENGAGE, ControlRequest.REARM,
                                  ControlRequest.DISENGAGE, ControlRequest.NONE)


def loader(*, engaged: bool = True, mode: CommandMode = LEG, latched: bool = False,
           fault: bool = False) -> LoaderState:
    return LoaderState(Axis.PITCH, 0.01, 0.0, 17.5, engaged, mode, fault, latched)


BASE = initial(LEG)
STATES: dict[str, AxisSupervision] = {
    "waiting": BASE,
    "engaging": dataclasses.replace(BASE, phase=Phase.ENGAGING, engage_start_s=NOW - 0.05,
                                    engage_sent_s=NOW - 0.05, mode_since_s=NOW - 0.05),
    # a recovery: ENGAGE sent while the safe law is rendered (a stop must fade it out)
    "re-engaging": dataclasses.replace(BASE, phase=Phase.ENGAGING, gain=1.0, rendering=True,
                                       attempts=1, engage_start_s=NOW - 0.05,
                                       engage_sent_s=NOW - 0.05, mode_since_s=NOW - 0.05),
    "running": dataclasses.replace(BASE, phase=Phase.RUNNING, gain=1.0, confirmed=True,
                                   mode_since_s=5.0, running_since_s=5.0),
    "safe": dataclasses.replace(BASE, phase=Phase.SAFE, gain=1.0),
    "latched": dataclasses.replace(BASE, phase=Phase.LATCHED, gain=1.0),
    "stopping": dataclasses.replace(BASE, phase=Phase.STOPPING, gain=0.5, stop_law=Law.FEEL),
    "stopping-safe": dataclasses.replace(BASE, phase=Phase.STOPPING, gain=0.5,
                                         stop_law=Law.SAFE),
    "stopped": dataclasses.replace(BASE, phase=Phase.STOPPED),
}

HEALTHY = Inputs(NOW, Evidence.FRESH, loader())
INPUTS: dict[str, Inputs] = {
    "absent": Inputs(NOW, Evidence.ABSENT),
    "healthy": HEALTHY,
    "passive": HEALTHY._replace(loader=loader(engaged=False)),
    "other-mode": HEALTHY._replace(loader=loader(mode=GRAD)),
    "latched": HEALTHY._replace(loader=loader(engaged=False, latched=True)),
    "fault": HEALTHY._replace(loader=loader(engaged=False, fault=True)),
    "stale": HEALTHY._replace(evidence=Evidence.STALE, state_age_s=0.08),
    "e2e": HEALTHY._replace(e2e_ok=False, e2e_failures=5),
    "foreign": HEALTHY._replace(foreign=True),
    "tx-failed": HEALTHY._replace(tx_ok=False),
    "stop": HEALTHY._replace(stop=True),
    "stop-stale": HEALTHY._replace(stop=True, evidence=Evidence.STALE),
    "rearm-latched": HEALTHY._replace(rearm=True,
                                         loader=loader(engaged=False, latched=True)),
    "rearm-passive": HEALTHY._replace(rearm=True, loader=loader(engaged=False)),
    "mode": HEALTHY._replace(mode=GRAD),
    # the loader's word, checked (loader_rt.runtime.word)
    "inconsistent": HEALTHY._replace(check=StateCheck.INCONSISTENT),
    "force-mismatch": HEALTHY._replace(check=StateCheck.FORCE),
    "frozen": HEALTHY._replace(check=StateCheck.FROZEN),
    "overrate": HEALTHY._replace(check=StateCheck.OVERRATE),
}
CHECKS = ("inconsistent", "force-mismatch", "frozen", "overrate")

SAFE_ = (Phase.SAFE, Law.SAFE, NONE)  # entering SAFE switches the loader to gradient mode
S = E.STOP_REQUESTED

# (state, input) -> (phase, law, control, events); the full product is checked below
TABLE: dict[tuple[str, str], tuple[Phase, Law, ControlRequest | None, tuple[EventKind, ...]]] = {}


def row(state: str, inputs: str, phase: Phase, law: Law, control: ControlRequest | None,
        *events: EventKind) -> None:
    TABLE[(state, inputs)] = (phase, law, control, events)


def safe(state: str, inputs: str, *events: EventKind) -> None:
    row(state, inputs, *SAFE_, *events)


# WAITING: engage on the first fresh, healthy state; a latched loader waits for the operator
row("waiting", "absent", Phase.WAITING, Law.NONE, None)
for name in ("healthy", "passive", "other-mode", "rearm-passive"):
    row("waiting", name, Phase.ENGAGING, Law.FEEL, ENGAGE, E.ENGAGE_SENT)
row("waiting", "mode", Phase.ENGAGING, Law.FEEL, ENGAGE, E.MODE_SWITCH, E.ENGAGE_SENT)
row("waiting", "latched", Phase.LATCHED, Law.SAFE, NONE, E.REARM_NEEDED)
row("waiting", "fault", Phase.LATCHED, Law.SAFE, NONE, E.REARM_NEEDED)
for name in ("stale", "e2e", "foreign", "tx-failed", *CHECKS):
    row("waiting", name, Phase.WAITING, Law.NONE, None)
row("waiting", "stop", Phase.STOPPED, Law.NONE, DISENGAGE, S, E.DISENGAGED)
row("waiting", "stop-stale", Phase.STOPPED, Law.NONE, DISENGAGE, S, E.DISENGAGED)
row("waiting", "rearm-latched", Phase.SAFE, Law.SAFE, REARM, E.OPERATOR_REARM)

# the data faults of an engaged axis and the event each raises
DATA_FAULTS = (("absent", E.STATE_LOST), ("latched", E.LOADER_LATCHED),
               ("fault", E.LOADER_LATCHED), ("rearm-latched", E.LOADER_LATCHED),
               ("stale", E.STATE_LOST), ("e2e", E.E2E_FAILURES),
               ("foreign", E.FOREIGN_SENDER), ("tx-failed", E.SEND_FAILURES),
               ("inconsistent", E.STATE_INCONSISTENT), ("force-mismatch", E.FORCE_MISMATCH),
               ("frozen", E.STATE_FROZEN), ("overrate", E.FOREIGN_SENDER))

# ENGAGING before the loader confirms: the feel law at full gain, taken over from the force
# found (the loop holds its offset until the loader confirms); confirmed -> RUNNING
for state in ("engaging", "re-engaging"):
    row(state, "healthy", Phase.RUNNING, Law.FEEL, None, E.ENGAGE_CONFIRMED, E.RUNNING)
    row(state, "passive", Phase.ENGAGING, Law.FEEL, None)
    row(state, "other-mode", Phase.ENGAGING, Law.FEEL, None)
    row(state, "rearm-passive", Phase.ENGAGING, Law.FEEL, None)
    row(state, "mode", Phase.ENGAGING, Law.FEEL, NONE, E.MODE_SWITCH)
    for name, kind in DATA_FAULTS:
        safe(state, name, kind)
# nothing rendered yet: disengage at once; a recovery fades the rendered law out first
row("engaging", "stop", Phase.STOPPED, Law.NONE, DISENGAGE, S, E.DISENGAGED)
row("engaging", "stop-stale", Phase.STOPPED, Law.NONE, DISENGAGE, S, E.DISENGAGED)
row("re-engaging", "stop", Phase.STOPPING, Law.FEEL, None, S)
row("re-engaging", "stop-stale", Phase.STOPPING, Law.SAFE, None, S, E.STATE_LOST)

# RUNNING: the loader's word is the truth
row("running", "healthy", Phase.RUNNING, Law.FEEL, None)
row("running", "mode", Phase.RUNNING, Law.FEEL, NONE, E.MODE_SWITCH)
safe("running", "passive", E.LOADER_DISENGAGED)
safe("running", "rearm-passive", E.LOADER_DISENGAGED)
safe("running", "other-mode", E.MODE_MISMATCH)
for name, kind in DATA_FAULTS:
    safe("running", name, kind)
row("running", "stop", Phase.STOPPING, Law.FEEL, None, S)
row("running", "stop-stale", Phase.STOPPING, Law.SAFE, None, S, E.STATE_LOST)

# SAFE (healthy hold not yet served): the safe law; recovery waits; operator re-arm acts
for name in ("absent", "healthy", "passive", "other-mode", "latched", "fault", "stale", "e2e",
             "foreign", "tx-failed", *CHECKS):
    row("safe", name, Phase.SAFE, Law.SAFE, None)
row("safe", "mode", Phase.SAFE, Law.SAFE, None, E.MODE_SWITCH)
row("safe", "stop", Phase.STOPPING, Law.SAFE, None, S)
row("safe", "stop-stale", Phase.STOPPING, Law.SAFE, None, S)
row("safe", "rearm-latched", Phase.SAFE, Law.SAFE, REARM, E.OPERATOR_REARM)
row("safe", "rearm-passive", Phase.ENGAGING, Law.FEEL, ENGAGE, E.OPERATOR_REARM, E.ENGAGE_SENT)

# LATCHED: only an operator re-arm leaves it
for name in ("absent", "healthy", "passive", "other-mode", "latched", "fault", "stale", "e2e",
             "foreign", "tx-failed", *CHECKS):
    row("latched", name, Phase.LATCHED, Law.SAFE, None)
row("latched", "mode", Phase.LATCHED, Law.SAFE, None, E.MODE_SWITCH)
row("latched", "stop", Phase.STOPPING, Law.SAFE, None, S)
row("latched", "stop-stale", Phase.STOPPING, Law.SAFE, None, S)
row("latched", "rearm-latched", Phase.SAFE, Law.SAFE, REARM, E.OPERATOR_REARM)
row("latched", "rearm-passive", Phase.ENGAGING, Law.FEEL, ENGAGE, E.OPERATOR_REARM,
    E.ENGAGE_SENT)

# STOPPING on the feel law: it switches to the safe law as soon as the state is not good
for name in ("healthy", "passive", "other-mode", "stop", "mode", "rearm-passive"):
    row("stopping", name, Phase.STOPPING, Law.FEEL, None)
for name in ("absent", "latched", "fault", "stale", "e2e", "foreign", "stop-stale",
             "rearm-latched", "tx-failed", *CHECKS):
    row("stopping", name, Phase.STOPPING, Law.SAFE, None, E.STOP_ON_SAFE_LAW)
for name in INPUTS:
    row("stopping-safe", name, Phase.STOPPING, Law.SAFE, None)
    row("stopped", name, Phase.STOPPED, Law.NONE, None)


def _run(state: str, inputs: str) -> tuple[AxisSupervision, Decision]:
    return supervise(CFG, STATES[state], INPUTS[inputs])


def test_the_table_covers_every_phase_and_input_class() -> None:
    missing = [k for k in itertools.product(STATES, INPUTS) if k not in TABLE]
    assert not missing
    phases = {s.phase for s in STATES.values()}
    assert phases == set(Phase)


@pytest.mark.parametrize(("state", "inputs"), sorted(TABLE), ids=lambda v: v)
def test_supervision_table(state: str, inputs: str) -> None:
    phase, law, control, events = TABLE[(state, inputs)]
    new, d = _run(state, inputs)
    assert (new.phase, d.law, d.control, tuple(e.kind for e in d.events)) == (
        phase, law, control, events)
    # invariants of every row
    if d.law is Law.FEEL:
        assert INPUTS[inputs].evidence is Evidence.FRESH, "feel law computed from a bad state"
    assert 0.0 <= d.gain <= 1.0
    assert d.mode is (GRAD if d.law is Law.SAFE else new.mode)
    if new.phase is Phase.SAFE and STATES[state].phase in (Phase.ENGAGING, Phase.RUNNING):
        assert d.blend, "the safe law must start from the force being rendered"
    if new.phase is Phase.ENGAGING and STATES[state].phase is not Phase.ENGAGING:
        assert d.blend, "an engage must take over from the force being rendered"
        assert d.gain == 1.0


# ------------------------------------------------------------------ the defects, as rows


def test_defect_engaged_bit_read_loader_drops_out_while_running() -> None:
    """Old: a passive loader was commanded while the daemon said RUNNING."""
    new, d = _run("running", "passive")
    assert new.phase is Phase.SAFE and d.law is Law.SAFE


def test_defect_lost_engage_is_resent_then_times_out() -> None:
    """Old: the single ENGAGE was never re-sent and never checked."""
    s = STATES["engaging"]
    passive = INPUTS["passive"]
    retry = dataclasses.replace(s, engage_sent_s=NOW - 0.1)
    new, d = supervise(CFG, retry, passive)
    assert d.control is ENGAGE and new.engage_sent_s == NOW and new.phase is Phase.ENGAGING
    late = dataclasses.replace(s, engage_start_s=NOW - CFG.engage_timeout_s)
    new, d = supervise(CFG, late, passive)
    assert new.phase is Phase.SAFE and [e.kind for e in d.events] == [E.ENGAGE_TIMEOUT]


def test_defect_stop_while_safe_keeps_the_safe_law() -> None:
    """Old: SIGTERM while SAFE ran the feel law on a 0.5-s-old state, open loop."""
    new, d = _run("safe", "stop-stale")
    assert d.law is Law.SAFE and new.stop_law is Law.SAFE
    assert d.gain == pytest.approx(1.0 - CFG.period_s / CFG.fade_out_s)


def test_defect_no_command_from_a_stale_state_while_stopping() -> None:
    _, d = _run("stopping", "stale")
    assert d.law is Law.SAFE and d.blend


def test_stop_fades_to_zero_then_disengages_once() -> None:
    s = STATES["stopping"]
    controls = []
    for _ in range(20):
        s, d = supervise(CFG, s, INPUTS["healthy"])
        controls.append(d.control)
    assert s.phase is Phase.STOPPED
    assert controls.count(DISENGAGE) == 1
    assert controls.index(DISENGAGE) == math.ceil(0.5 / (CFG.period_s / CFG.fade_out_s)) - 1


def test_defect_rearm_is_bounded_with_backoff_then_waits_for_the_operator() -> None:
    """Old: re-armed a persistently faulty loader every 1.2 s forever."""
    s = dataclasses.replace(STATES["safe"])
    t, sent = NOW, []
    inp = INPUTS["latched"]
    for _ in range(round(60 / CFG.period_s)):
        s, d = supervise(CFG, s, inp._replace(now_s=t))
        if d.control is REARM:
            sent.append(t)
        if s.engage_when_clear and t - s.rearm_sent_s > 0.3:
            pass  # the loader stays latched: the re-arm did not take
        t += CFG.period_s
    assert len(sent) == CFG.rearm_attempts
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert gaps == sorted(gaps) and gaps[-1] > gaps[0] * 1.5  # back-off
    assert s.phase is Phase.LATCHED
    # then only an operator re-arm acts
    s, d = supervise(CFG, s, INPUTS["rearm-latched"]._replace(now_s=t))
    assert d.control is REARM and s.attempts == 0


@pytest.mark.parametrize("word", ["latched", "fault"])
def test_without_rearm_latched_a_loaders_own_latch_waits_for_the_operator(word: str) -> None:
    """``rearm_latched = false`` (the ODrive profile): a loader that latched its fault or
    watchdog is LATCHED at the first attempt, said once; a lost state still recovers."""
    off = dataclasses.replace(CFG, rearm_latched=False)
    s, t, kinds = STATES["safe"], NOW, []
    for _ in range(round(30 / CFG.period_s)):
        s, d = supervise(off, s, INPUTS[word]._replace(now_s=t))
        assert d.control in (None, NONE)
        kinds += [e.kind for e in d.events]
        t += CFG.period_s
    assert s.phase is Phase.LATCHED and kinds == [E.REARM_HELD]
    s, d = supervise(off, s, INPUTS["rearm-latched"]._replace(now_s=t))
    assert d.control is REARM  # the operator's re-arm acts
    # data lost, then back: re-engaged by the policy, as with rearm_latched on
    s, t = STATES["safe"], NOW
    for _ in range(round(1.2 / CFG.period_s)):
        s, d = supervise(off, s, INPUTS["passive"]._replace(now_s=t))
        t += CFG.period_s
        if d.control is ENGAGE:
            break
    assert d.control is ENGAGE and s.attempts == 1


def test_defect_fresh_daemon_does_not_rearm_a_latched_loader() -> None:
    """Old: a freshly started daemon re-armed a latched loader after 1.1 s on its own."""
    s, t = STATES["waiting"], NOW
    for _ in range(round(30 / CFG.period_s)):
        s, d = supervise(CFG, s, INPUTS["latched"]._replace(now_s=t))
        assert d.control in (None, NONE)
        t += CFG.period_s
    assert s.phase is Phase.LATCHED
    # with the policy switched on it does, within the attempts
    on = dataclasses.replace(CFG, rearm_at_startup=True)
    s, t, rearms = STATES["waiting"], NOW, 0
    for _ in range(round(30 / CFG.period_s)):
        s, d = supervise(on, s, INPUTS["latched"]._replace(now_s=t))
        rearms += d.control is REARM
        t += CFG.period_s
    assert rearms == on.rearm_attempts


def test_recovery_after_rearm_engages_when_the_latch_clears() -> None:
    s, d = _run("safe", "rearm-latched")
    assert s.engage_when_clear
    s, d = supervise(CFG, s, INPUTS["passive"]._replace(now_s=NOW + 0.03))
    assert s.phase is Phase.ENGAGING and d.control is ENGAGE


def test_attempts_are_forgiven_after_a_long_run() -> None:
    s = dataclasses.replace(STATES["running"], attempts=2, running_since_s=NOW - 61)
    s, _ = supervise(CFG, s, INPUTS["healthy"])
    assert s.attempts == 0


def test_supervision_config_from_the_profile() -> None:
    profile = load_profile("dms-pitch")
    cfg = SupervisionConfig.from_profile(profile)
    assert cfg.period_s == profile.period_s and cfg.fade_out_s == profile.fade_out_s
    assert cfg.rearm_at_startup is False and cfg.rearm_attempts == 3
    assert cfg.rearm_latched is True
    assert SupervisionConfig.from_profile(load_profile("dms-pitch-odrive")).rearm_latched is False


# --------------------------------------------------------------------------- the steady shortcut

def _full_rules(state: AxisSupervision, inp: Inputs) -> tuple[AxisSupervision, Decision]:
    from loader_rt.feel.supervision import _supervise
    return _supervise(CFG, state, inp)


@pytest.mark.parametrize(("state", "inp"), list(itertools.product(STATES, INPUTS)))
def test_steady_shortcut_decides_as_the_rules(state: str, inp: str) -> None:
    """``supervise`` skips the rules on a steady RUNNING frame; on every table pair it
    returns exactly what the full rules return."""
    assert supervise(CFG, STATES[state], INPUTS[inp]) == _full_rules(STATES[state], INPUTS[inp])


def test_steady_shortcut_every_running_frame() -> None:
    """Every combination of the loader's bits, the data verdicts, the requests and the
    running state's timers (attempts reset due or not, a mode mismatch timed out or not):
    the shortcut and the full rules agree (exhaustive: a random sample would rarely hit
    the one combination that matters)."""
    checked = 0
    # the loader's four bits (16 words), or no loader word at all: 17 loader inputs (the
    # bits of an absent word are not inputs, so they are not iterated with it)
    words = [loader(engaged=engaged, mode=mode, latched=latched, fault=fault)
             for engaged, mode, latched, fault in itertools.product(
                 (True, False), (LEG, GRAD), (False, True), (False, True))]
    for (lv, evidence, e2e_ok, tx_ok, foreign, stop, rearm, request, attempts, state_mode,
         running_for_s, mode_for_s, check) in itertools.product(
            [*words, None], list(Evidence), (True, False), (True, False), (False, True),
            (False, True), (False, True), (None, LEG, GRAD), (0, 2), (LEG, GRAD),
            (0.5, 61.0), (0.1, 0.5), (None, StateCheck.FROZEN)):
        state = dataclasses.replace(STATES["running"], mode=state_mode, attempts=attempts,
                                    running_since_s=NOW - running_for_s,
                                    mode_since_s=NOW - mode_for_s)
        inp = Inputs(NOW, evidence, lv, e2e_ok=e2e_ok, tx_ok=tx_ok, foreign=foreign, stop=stop,
                     rearm=rearm, mode=request, check=check)
        assert supervise(CFG, state, inp) == _full_rules(state, inp), (state, inp)
        checked += 1
    assert checked == 17 * 2 ** 10 * 3 * 3  # 17 loader inputs, 10 two-way, 2 three-way
