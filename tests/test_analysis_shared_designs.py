"""One AxisConfig -> model mapping for the compensated law (issue 19, point 5): the
stability guard and the feel loop's law tables use the same designs, made once."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest

from loader_rt.analysis import compensated, identify
from loader_rt.analysis.loop import Loop, coefficients, lag_coefficients
from loader_rt.config import Profile, load_profile
from loader_rt.feel import compensated as law_mod
from loader_rt.feel.computer import FeelParams
from loader_rt.runtime import guard
from loader_rt.runtime.daemon import Daemon, RunOptions

TABLE = ((-0.15, -297.5), (-0.05, -87.5), (0.0, 0.0), (0.05, 87.5), (0.15, 297.5))


def _paper(name: str = "f5e-pitch", **axis: object) -> Profile:
    """T = 1/32 s with about twice the continuous damping (a law stable on its own)."""
    return load_profile(name).replace(period_s=1 / 32, compensated=True).replace_axes(
        hardware_damping_n_s_per_m=120.0, **axis)


@pytest.mark.parametrize(("name", "axis"), [("f5e-pitch", {}),
                                            ("dms-pitch", {"gradient_table": TABLE})],
                         ids=["linear-lag", "table"])
def test_the_law_table_renders_the_guards_designs(name: str, axis: dict[str, object]) -> None:
    profile = _paper(name, **axis)
    cfg = profile.axes[0]
    designs = guard.compensated_designs(profile)[cfg.axis]
    params = FeelParams.from_axis(cfg, profile.period_s)
    # the feel computer's own route (FeelParams -> design_law) gives the same laws
    assert law_mod.LawTable.from_designs(designs).laws == law_mod.LawTable.for_spring(params).laws
    assert designs.gradients_n_per_m == law_mod.LawTable.for_spring(params).gradients_n_per_m
    assert guard.check_compensated(profile)[0] == designs.centre
    assert designs.centre.gradient_n_per_m == pytest.approx(
        designs.centre.k_effective_n_per_m - cfg.bob_weight_n_per_rad * cfg.gearing_rad_per_m)


def test_the_daemon_designs_once(monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[float] = []
    real = compensated.axis_designs.design_compensated

    def counting(loop: Loop, *args: object, **kwargs: object) -> compensated.CompensatedDesign:
        made.append(float(loop.k))
        return real(loop, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(compensated.axis_designs, "design_compensated", counting)
    profile = _paper("dms-pitch", gradient_table=TABLE)
    daemon = Daemon(profile, RunOptions(sim=True, simulated_clock=True, duration_s=1.5,
                                        pilot="step:20"), say=lambda text: None)
    summary = asyncio.run(daemon.run())
    assert summary["mode"] == "compensated"
    assert sorted(made) == sorted(daemon.axis_designs[profile.axes[0].axis].gradients_n_per_m)
    rt = daemon.loop.axes[profile.axes[0].axis]  # type: ignore[union-attr]
    assert rt.laws is not None
    assert rt.laws.laws == law_mod.LawTable.from_designs(daemon.axis_designs[rt.axis]).laws


def test_a_refused_axis_is_named_once_for_guard_and_loop() -> None:
    profile = load_profile("dms-pitch").replace(compensated=True).replace_axes(
        hardware_damping_n_s_per_m=59.84)
    with pytest.raises(Exception, match=r"^axis pitch \(gradient 1751.26 N/m\): compensated "
                                        r"law refused") as guard_err:
        guard.compensated_designs(profile)
    with pytest.raises(type(guard_err.value)) as table_err:
        law_mod.LawTable.for_axis(profile.axes[0], profile.period_s)
    assert str(table_err.value) == str(guard_err.value)


@pytest.mark.parametrize(("period_s", "tau_s"), [(1 / 32, 0.05), (1e-3, 0.05), (0.02, 0.0)],
                         ids=["f5e", "1kHz", "no-lag"])
def test_lag_coefficients_closed_form(period_s: float, tau_s: float) -> None:
    k2 = 3.2808
    a4, a5 = (float(c) for c in lag_coefficients(period_s, tau_s, k2))
    want = math.exp(-period_s / tau_s) if tau_s > 0 else 0.0
    assert a4 == want and a5 == k2 * (1.0 - want)
    # the step of delta_e' = (K2 x - delta_e) / tau over T with x held: the ZOH-exact filter
    if tau_s > 0:
        h = period_s / 20000
        de = 0.0
        for _ in range(20000):
            de += h * (k2 * 1.0 - de) / tau_s
        assert de == pytest.approx(a5, rel=1e-4)
    # the analysis loop, the feel computer and the compensated plant use these values
    c = coefficients(Loop(1.0, 1.0, 1000.0, period_s, gearing_rad_per_m=k2, actuator_lag_s=tau_s))
    assert (float(c.a4), float(c.a5)) == (a4, a5)
    cfg = load_profile("f5e-pitch").replace(period_s=period_s).axes[0]
    p = FeelParams.from_axis(dataclasses.replace(cfg, gearing_rad_per_m=k2, actuator_lag_s=tau_s),
                             period_s)
    assert (p.lag_a4, p.lag_a5) == (a4, a5)
    plant = compensated.plant_polynomials(1.0, 1.0, period_s, 10.0, k2, tau_s)
    assert plant.lag[0] == (-a4 if tau_s > 0 else 1.0)


def test_sampled_loop_order_makes_the_legacy_fit_exact() -> None:
    """The ARX order the run summary fits the legacy loop's frame-rate response with
    (its state size, less delta_e without lag) reproduces every pole of the model's
    state matrix (brief section 2 recursion)."""
    from loader_rt.analysis import closed_loop_poles, step_response

    for tau in (0.0, 0.05):
        loop = Loop(1.042, 120.0, 1751.26, 1 / 32, software_damping_n_s_per_m=5.0,
                    bob_weight_n_per_rad=48.9, gearing_rad_per_m=3.2808, actuator_lag_s=tau)
        y = np.asarray(step_response(loop, 60).position, dtype=float)
        order = identify.sampled_loop_order(tau)
        roots = identify.arx_poles(y, order)
        assert roots is not None and len(roots) == order
        # every non-zero pole of the model's state matrix is found by the fit
        model = closed_loop_poles(loop)
        for p in model[np.abs(model) > 1e-9]:
            assert np.min(np.abs(roots - p)) < 1e-6
        assert np.count_nonzero(np.abs(model) > 1e-9) <= order
