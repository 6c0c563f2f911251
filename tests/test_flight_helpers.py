"""Pure flight helpers: bob-weight modes (paper Fig. 7), the link's hold/fade
bookkeeping, and the ISA airspeed relations (against published ISA values)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.flight.atmosphere import (
    dynamic_pressure_from_cas_pa,
    impact_pressure_pa,
    isa_pressure_pa,
)
from loader_rt.flight.bobweight import BobState, bob_weight, initial_bob_state
from loader_rt.flight.config import BobWeightMode
from loader_rt.flight.fade import FadeParams, LinkHealth, blend, health_step

KB = 44.48  # N/g, the paper's 10 lb/g (brief section 3)


@given(st.floats(-3, 9), st.floats(0.8, 1.2))
def test_total_uses_one_g_manoeuvre_trims_out_the_trimmed_n_z(n_z: float, n_trim: float) -> None:
    _, total = bob_weight(BobWeightMode.TOTAL, KB, n_z, initial_bob_state(n_trim), period_s=0.03)
    _, split = bob_weight(BobWeightMode.MANOEUVRE, KB, n_z, initial_bob_state(n_trim), period_s=0.03)
    assert total.total_n == pytest.approx(KB * (n_z - 1.0), abs=1e-9)
    assert total.trim_n == 0.0
    # held reference: everything about the trimmed n_z is fast, nothing is trim force
    assert split.manoeuvre_n == pytest.approx(KB * (n_z - n_trim), abs=1e-9)
    assert split.trim_n == 0.0
    # hands-off at the trimmed condition: no force at all
    _, at_trim = bob_weight(BobWeightMode.MANOEUVRE, KB, n_trim, initial_bob_state(n_trim),
                            period_s=0.03)
    assert at_trim.total_n == 0.0


def test_manoeuvre_reference_follows_with_its_time_constant() -> None:
    # a sustained 2 g: after one time constant the reference has moved 1 - 1/e of the way
    tau, period = 4.0, 0.01
    state = initial_bob_state(1.0)
    for _ in range(round(tau / period)):
        state, force = bob_weight(BobWeightMode.MANOEUVRE, KB, 2.0, state, period_s=period,
                                  trim_follow_s=tau)
    assert state.n_ref_g == pytest.approx(1.0 + (1.0 - math.exp(-1.0)), rel=1e-9)
    assert force.manoeuvre_n == pytest.approx(KB * (2.0 - state.n_ref_g))
    # what the reference followed became slow trim force; the total is unchanged
    assert force.trim_n == pytest.approx(KB * (state.n_ref_g - 1.0))
    assert force.total_n == pytest.approx(KB * 1.0)


@pytest.mark.parametrize("mode", list(BobWeightMode), ids=lambda m: m.value)
def test_non_finite_load_factor_gives_no_manoeuvre_force(mode: BobWeightMode) -> None:
    _, f = bob_weight(mode, KB, math.nan, BobState(1.0), period_s=0.01)
    assert f.manoeuvre_n == 0.0 and math.isfinite(f.total_n)


def _run(params: FadeParams, fresh: list[bool]) -> list[LinkHealth]:
    h, out = LinkHealth(), []
    for f in fresh:
        h = health_step(params, h, f)
        out.append(h)
    return out


def test_hold_then_fade_then_recover() -> None:
    p = FadeParams(period_s=0.01, stale_after_frames=3, fade_after_s=0.1, fade_s=0.5)
    fresh = [True] * 10 + [False] * 100 + [True] * 80
    hs = _run(p, fresh)
    # holding: the first two empty frames are not yet stale, the third is
    assert [h.stale for h in hs[10:13]] == [False, False, True]
    # full feel until the gap exceeds fade_after_s (10 frames), then it fades
    assert all(h.blend == 1.0 for h in hs[:20])
    assert hs[21].blend < 1.0
    assert hs[109].blend == 0.0  # 0.5 s of fade reached 0 by the end of the gap
    # data back: fresh at once, the feel ramps back over fade_s
    assert not hs[110].stale and 0 < hs[115].blend < 1 and hs[-1].blend == 1.0
    steps = [abs(b.blend - a.blend) for a, b in itertools.pairwise(hs)]
    assert max(steps) <= 1.5 * p.period_s / p.fade_s + 1e-12  # smoothstep slope bound


@given(st.lists(st.booleans(), min_size=1, max_size=300), st.floats(0.05, 2.0))
def test_the_blend_never_steps(fresh: list[bool], fade_s: float) -> None:
    p = FadeParams(period_s=0.01, stale_after_frames=2, fade_after_s=0.05, fade_s=fade_s)
    hs = [LinkHealth(), *_run(p, fresh)]
    for a, b in itertools.pairwise(hs):
        assert 0.0 <= b.blend <= 1.0
        assert abs(b.blend - a.blend) <= 1.5 * p.period_s / fade_s + 1e-12


def test_blend_helper() -> None:
    assert blend(3000.0, 1000.0, 0.25) == pytest.approx(1500.0)
    assert blend(math.nan, 1000.0, 1.0) == 1000.0


@pytest.mark.parametrize(("altitude_m", "pressure_pa"), [
    (0.0, 101_325.0), (3_048.0, 69_681.7), (6_096.0, 46_563.3), (11_000.0, 22_632.1),
    (15_000.0, 12_044.6),
], ids=["sl", "10kft", "20kft", "tropopause", "15km"])
def test_isa_pressure_matches_the_standard_table(altitude_m: float, pressure_pa: float) -> None:
    assert isa_pressure_pa(altitude_m) == pytest.approx(pressure_pa, rel=2e-4)


def test_at_sea_level_cas_is_true_airspeed() -> None:
    v = 150.0
    rho0 = 1.225
    assert dynamic_pressure_from_cas_pa(v, 0.0) == pytest.approx(0.5 * rho0 * v * v, rel=1e-3)
    # impact pressure exceeds q by the compressibility term ~ q M^2 / 4
    m = v / 340.294
    assert impact_pressure_pa(v) == pytest.approx(0.5 * rho0 * v * v * (1 + m * m / 4), rel=2e-3)


def test_a_suspect_link_is_stale_at_once_and_fades_without_a_step() -> None:
    params = FadeParams(0.01, stale_after_frames=3, fade_after_s=0.25, fade_s=0.1)
    h = LinkHealth()
    blends = [h.blend]
    for k in range(30):  # fresh data every frame, but implausible for the first 15
        h = health_step(params, h, True, suspect=k < 15)
        assert h.stale is (k < 15)
        blends.append(h.blend)
    assert blends[15] == 0.0  # faded within fade_s, not after fade_after_s
    assert blends[-1] == 1.0  # and back once the data passes
    assert max(abs(b - a) for a, b in itertools.pairwise(blends)) <= 1.5 * 0.01 / 0.1 + 1e-12
