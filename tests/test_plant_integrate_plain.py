"""``_integrate``'s plain sampled-and-held loop against its general loop, bit for bit.

:func:`loader_rt.plant.dynamics._integrate` hands the plain case (no friction, slew
limit, dead band, ideal step, pilot break or stuck stick) to ``_integrate_plain``.
The general loop is the reference: asked with ``split=True`` for a continuous pilot
input (whose left limit is its value, so the general loop computes the same
thing), it never takes the plain loop. Held laws and fades, the end stops and the
force limit are all reached (the strategies straddle the travel and the limit).
"""

from __future__ import annotations

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from loader_rt.plant import dynamics
from loader_rt.plant.dynamics import Drive, Law, PlantParams, PlantState
from loader_rt.plant.pilot import Sine, Step
from loader_rt.runtime.sim import Shifted


@settings(max_examples=300, deadline=None)
@given(
    mass=st.floats(0.5, 20.0), damping=st.floats(0.0, 200.0),
    travel=st.floats(0.01, 0.1), kstop=st.floats(0.0, 2e5), lim=st.floats(5.0, 400.0),
    k=st.floats(0.0, 8000.0), c=st.floats(0.0, 80.0), x0=st.floats(-0.02, 0.02),
    f=st.floats(-300.0, 300.0), f_start=st.floats(-300.0, 300.0),
    fading=st.booleans(), fade_from=st.floats(-0.002, 0.002), fade_s=st.floats(1e-4, 0.01),
    x=st.floats(-0.15, 0.15), v=st.floats(-3.0, 3.0),
    amp=st.floats(0.0, 200.0), hz=st.floats(0.0, 40.0),
    t0=st.floats(0.0, 2.0), n=st.integers(1, 12), h=st.floats(2e-5, 2e-4),
    kind=st.sampled_from(["sine", "step", "shifted"]), t_step=st.floats(-0.01, 2.01),
)
def test_plain_loop_is_the_general_loop(
    mass: float, damping: float, travel: float, kstop: float, lim: float, k: float, c: float,
    x0: float, f: float, f_start: float, fading: bool, fade_from: float, fade_s: float,
    x: float, v: float, amp: float, hz: float, t0: float, n: int, h: float, kind: str,
    t_step: float,
) -> None:
    params = PlantParams(mass_kg=mass, hardware_damping_n_s_per_m=damping, inner_step_s=h,
                         travel_m=travel, stop_gradient_n_per_m=kstop, force_limit_n=lim)
    target = Law(k, c, x0, f)
    drive = (Drive(target, Law.force(f_start), t0 + fade_from, fade_s) if fading
             else Drive(target))
    grid = [t0 + h * i for i in range(n + 1)]
    # a step (flat on either side: the plain loop skips its calls) off the grid's instants,
    # where its left limit is its value (so the general loop computes the same thing)
    pilot = (Sine(amp, hz, 0.1) if kind == "sine" else Step(amp, t_step) if kind == "step"
             else Shifted(Step(amp, t_step), 0.003))
    assume(all(abs(t - t_step) > 1e-9 and abs(t - t_step - 0.003) > 1e-9 for t in grid))
    state = PlantState(x, v, 1.5, False, t0)
    is_fading = drive.fading(grid[0], grid[-1])
    plain = dynamics._integrate(state, params, drive, pilot, grid, False, is_fading, False)
    general = dynamics._integrate(state, params, drive, pilot, grid, False, is_fading, True)
    assert repr(plain) == repr(general)


def test_plain_loop_is_taken_and_reaches_the_stop_and_the_limit() -> None:
    """The plain loop runs (not the general one) and its regimes are reached: a stick
    beyond the travel (stop force) with the law force clipped at the limit."""
    params = PlantParams(mass_kg=2.0, hardware_damping_n_s_per_m=10.0, inner_step_s=1e-4,
                         travel_m=0.02, stop_gradient_n_per_m=5e4, force_limit_n=50.0)
    drive = Drive(Law(4000.0, 20.0, 0.0, 0.0))
    grid = [1e-4 * i for i in range(11)]
    state = PlantState(0.03, 0.0, 0.0, False, 0.0)
    calls: list[int] = []
    plain = dynamics._integrate_plain

    def spy(*args: object) -> PlantState:
        calls.append(1)
        return plain(*args)  # type: ignore[arg-type]

    dynamics._integrate_plain = spy  # type: ignore[assignment]
    try:
        out = dynamics._integrate(state, params, drive, Sine(0.0, 1.0), grid, False, False,
                                  False)
    finally:
        dynamics._integrate_plain = plain  # type: ignore[assignment]
    assert calls == [1]
    # 4000 N/m * 0.03 m = 120 N > 50 N: clipped; the stop spring pushes the stick back
    assert out.law_force_n == -50.0 or out.law_force_n == 50.0
    assert out.position_m < 0.03
    ref = dynamics._integrate(state, params, drive, Sine(0.0, 1.0), grid, False, False, True)
    assert repr(out) == repr(ref)
