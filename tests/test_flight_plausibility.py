"""Flight-data plausibility (loader_rt.flight.plausibility): range and rate limits,
the floor under bunched packets, the run that makes a link suspect, and a
restarted stream accepted only once it is consistent with itself."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from loader_rt.flight.plausibility import (
    Claim,
    Plausibility,
    PlausibilityFilter,
    Verdict,
    range_verdict,
    rate_verdict,
)

LIMITS = Plausibility()
LEVEL = Claim(1.0, 150.0, 17_000.0, 3048.0)


@pytest.mark.parametrize(("claim", "verdict"), [
    (LEVEL, Verdict.OK),
    (Claim(40.0, 150.0, 17_000.0, 3048.0), Verdict.N_Z_RANGE),
    (Claim(-6.0, 150.0, 17_000.0, 3048.0), Verdict.N_Z_RANGE),
    (Claim(1.0, 2000 * 1852 / 3600, 17_000.0, 3048.0), Verdict.AIRSPEED_RANGE),
    (Claim(1.0, -1.0, 17_000.0, 3048.0), Verdict.AIRSPEED_RANGE),
    (Claim(1.0, 150.0, 400_000.0, 3048.0), Verdict.Q_RANGE),
    (Claim(1.0, 150.0, 17_000.0, 40_000.0), Verdict.ALTITUDE_RANGE),
    (Claim(math.nan, 150.0, 17_000.0, 3048.0), Verdict.N_Z_RANGE),
], ids=["level", "40g", "-6g", "2000kt", "negative-cas", "q", "altitude", "nan"])
def test_ranges(claim: Claim, verdict: Verdict) -> None:
    assert range_verdict(LIMITS, claim) is verdict


def test_rates_are_judged_over_at_least_the_floor() -> None:
    pull = Claim(1.9, 150.0, 17_000.0, 3048.0)
    # 0.9 g in 0 s: judged over the 0.05 s floor, 20 g/s allows 1 g
    assert rate_verdict(LIMITS, LEVEL, pull, 0.0) is Verdict.OK
    assert rate_verdict(LIMITS, LEVEL, Claim(2.1, 150.0, 17_000.0, 3048.0), 0.0) is (
        Verdict.N_Z_RATE)
    assert rate_verdict(LIMITS, LEVEL, Claim(2.1, 150.0, 17_000.0, 3048.0), 0.1) is Verdict.OK
    assert rate_verdict(LIMITS, LEVEL, Claim(1.0, 150.0, 19_000.0, 3048.0), 0.01) is (
        Verdict.Q_RATE)


def test_a_run_makes_it_suspect_and_a_good_sample_clears_it() -> None:
    f = PlausibilityFilter(LIMITS)
    assert f.judge(LEVEL, 0.0) is Verdict.OK
    bad = Claim(40.0, 150.0, 17_000.0, 3048.0)
    assert [f.judge(bad, 0.01 * k) for k in range(1, 4)] == [Verdict.N_Z_RANGE] * 3
    assert f.suspect and f.run == 3
    assert f.judge(LEVEL, 0.05) is Verdict.OK and not f.suspect


def test_a_restart_is_accepted_after_a_self_consistent_stream() -> None:
    f = PlausibilityFilter(LIMITS)
    f.judge(LEVEL, 0.0)
    fast = Claim(0.98, 200.0, 30_000.0, 3048.0)  # q jumped: another condition
    verdicts = [f.judge(fast, 0.01 * k) for k in range(1, 17)]
    assert verdicts[:15] == [Verdict.Q_RATE] * 15 and verdicts[15] is Verdict.RESTART
    assert f.judge(fast, 0.2) is Verdict.OK  # the new reference
    # an alternating injector never forms a restart
    g = PlausibilityFilter(LIMITS)
    g.judge(LEVEL, 0.0)
    for k in range(1, 60):
        jump = Claim(6.0 if k % 2 else 1.0, 150.0, 17_000.0, 3048.0)
        assert g.judge(jump, 0.01 * k) is (Verdict.N_Z_RATE if k % 2 else Verdict.OK)


@given(st.floats(allow_nan=True), st.floats(allow_nan=True), st.floats(allow_nan=True),
       st.floats(allow_nan=True), st.floats(0.0, 1.0))
@example(n_z=11.0, cas=150.0, q=1.0, alt=0.0, dt=0.0)
def test_nothing_out_of_range_is_ever_accepted(n_z: float, cas: float, q: float, alt: float,
                                               dt: float) -> None:
    f = PlausibilityFilter(LIMITS)
    f.judge(LEVEL, 0.0)
    c = Claim(n_z, cas, q, alt)
    verdict = f.judge(c, dt)
    if verdict.accepted:
        assert range_verdict(LIMITS, c) is Verdict.OK
