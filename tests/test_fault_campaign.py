"""The safety fault campaign (issue 8), simulated clock, in-process bus, deterministic.

Each fault of :data:`loader_rt.testing.faults.FAULTS_CAMPAIGN` is injected into
the closed loop (feel computer, virtual loader, a third node); its judge checks
the outcome: the force step between consecutive rendered samples within the
configured limit, the stick never driven by a command that was not the feel
computer's, safe or latched within the stated number of frames, the right
counters and events. ``tools/fault_campaign.py`` runs the same faults across
processes.
"""

from __future__ import annotations

import pytest

from loader_rt.codec import Codec
from loader_rt.feel.supervision import EventKind, Phase
from loader_rt.messages import Axis, ForceCommand, GradientCommand
from loader_rt.testing.faults import FAULTS_CAMPAIGN, FIELD_BITS, Fault, judge, run_in_process


@pytest.mark.parametrize("fault", FAULTS_CAMPAIGN, ids=lambda f: f.name.replace(" ", "-"))
def test_fault(fault: Fault) -> None:
    run = run_in_process(fault)
    observed, ok = judge(run)
    assert ok, f"{fault.name}: expected {fault.expected}; observed {observed}"


def test_a_clean_run_passes_every_invariant() -> None:
    """The judges are not vacuous: a clean run has no foreign sample and small steps, and
    the reaction judge fails when nothing happens."""
    clean = Fault("clean", "", lambda run, t: None, lambda run: ("", True))
    run = run_in_process(clean)
    assert run.foreign_samples() == 0
    assert 0.0 < run.max_step_n() < 5.0
    assert run.first_fault_s(0.0) is None
    assert run.phases[-1][1] is Phase.RUNNING
    from loader_rt.testing.faults import reacted

    assert reacted(run, 10)[1] is False


def test_raw_field_bits_match_the_dbc() -> None:
    codec = Codec()
    for (cls, name), (shift, length) in FIELD_BITS.items():
        frame = codec._by_key[(cls, Axis.PITCH)]  # the compiled layout from the DBC
        fields = [e[0] for e in frame.encoder]
        dec = frame.decoder[fields.index(name)]
        assert (dec[0], dec[1].bit_length()) == (shift, length), (cls, name)
    assert {cls for cls, _ in FIELD_BITS} == {GradientCommand, ForceCommand}


def test_restart_against_a_latched_loader_waits_for_the_operator() -> None:
    """Default configuration: a feel computer started against a latched loader never
    re-engages it on its own; SIGUSR1 (request_rearm) does."""

    def latch_first(run):  # type: ignore[no-untyped-def]
        sup = run.loader.supervisor(Axis.PITCH)
        sup._latch(0.0, 0.0, "left latched by a crashed feel computer", fault=False)

    def operator(run, t):  # type: ignore[no-untyped-def]
        if abs(t - 6.0) < 1e-9:
            run.loop.request_rearm()

    fault = Fault("restart", "", operator, lambda run: ("", True), setup=latch_first,
                  at_s=6.0, duration_s=8.0, cross_process=False)
    run = run_in_process(fault)
    phases = {p for t, p in run.phases if t < 6.0}
    assert Phase.LATCHED in phases and Phase.RUNNING not in phases and Phase.ENGAGING not in phases
    assert not any(s.engaged for s in run.samples if s.t_s < 6.0)
    kinds = run.loop.events.kinds()  # type: ignore[union-attr]
    assert EventKind.REARM_NEEDED in kinds and EventKind.OPERATOR_REARM in kinds
    assert run.phases[-1][1] is Phase.RUNNING
