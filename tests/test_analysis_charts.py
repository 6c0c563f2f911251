"""analysis/charts.py (moved from cli/analyze.py) and analysis/model.py: the chart data
(legacy pinned to the paper's chart family, compensated counterparts) and the one
AxisConfig -> Loop mapping used by the guard and the CLI."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from loader_rt.analysis import Loop, charts, compensated, model, paper
from loader_rt.config import load_profile
from loader_rt.errors import ConfigError, StabilityError
from loader_rt.feel.computer import FeelParams, centre_gradient
from loader_rt.messages import Axis
from loader_rt.runtime import guard


def test_csv_holds_the_paper_family_and_the_compensated_columns(tmp_path: Path) -> None:
    charts.write_charts(tmp_path, 5)
    x = paper.chart_abscissa(5)
    _, d = paper.chart_family(x)
    with (tmp_path / "fig11.csv").open() as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], np.array(rows[1:], dtype=float)
    assert head[1].startswith("frequency_ratio_K_") and head[4].startswith("compensated_")
    np.testing.assert_allclose(body[:, 1:4].T, d.frequency_ratio, rtol=1e-5)
    # the compensated loop keeps omega_n = omega_c wherever a design exists
    comp = body[:, 4:7]
    assert np.all(np.abs(comp[np.isfinite(comp)] - 1.0) < 1e-6)
    assert np.isfinite(comp).sum() >= comp.size - 3


def test_required_damping_is_the_smallest_accepted() -> None:
    wc = math.sqrt(paper.GRADIENT_N_PER_M / paper.MASS_KG)
    small = Loop(paper.MASS_KG, 0.0, paper.GRADIENT_N_PER_M, 0.05 * 2 * math.pi / wc)
    assert charts.required_damping_factor(small) == 1.0
    loop = Loop(paper.MASS_KG, 0.0, paper.GRADIENT_N_PER_M, 1 / 32)
    f = charts.required_damping_factor(loop)
    assert 1.2 < f < 2.5
    b_c = 2 * 0.7 * math.sqrt(paper.GRADIENT_N_PER_M * paper.MASS_KG)
    at = compensated.design_compensated(loop.replace(damping_n_s_per_m=f * b_c))
    assert np.max(np.abs(compensated.law_poles(at))) <= charts.LAW_RADIUS_MAX
    below = compensated.design_compensated(loop.replace(damping_n_s_per_m=0.97 * f * b_c),
                                           allow_unstable_law=True)
    assert np.max(np.abs(compensated.law_poles(below))) > charts.LAW_RADIUS_MAX


def test_write_charts_refuses_existing_output(tmp_path: Path) -> None:
    charts.write_charts(tmp_path, 3, force=False)
    with pytest.raises(ConfigError, match="--force"):
        charts.write_charts(tmp_path, 3, force=False)


TABLE = ((-0.1, -300.0), (-0.02, -30.0), (0.0, 0.0), (0.03, 45.0), (0.1, 400.0))


def _axis(**changes: object):  # type: ignore[no-untyped-def]
    return dataclasses.replace(load_profile("f5e-pitch").axis(Axis.PITCH), **changes)


def test_local_gradient_of_a_table() -> None:
    axis = _axis(gradient_table=TABLE)
    # at the break point at 0: the mean of the adjacent segments (1500 and 1500)
    assert model.local_gradient(axis, 0.0) == pytest.approx(1500.0)
    assert model.local_gradient(axis, 0.05) == pytest.approx(355.0 / 0.07)
    assert model.local_gradient(axis, -0.5) == pytest.approx(270.0 / 0.08)  # end segment
    assert model.local_gradient(_axis(), 0.05) == 1751.26  # no table: K
    # the feel computer's centre secant agrees at the centre
    p = FeelParams.from_axis(axis, 1 / 32)
    assert centre_gradient(p) == pytest.approx(model.local_gradient(axis, 0.0))


def test_one_mapping_for_guard_and_model() -> None:
    axis = _axis(gradient_table=((-0.1, -100.0), (0.0, 0.0), (0.1, 300.0)))
    loop = model.loop_of(axis, 1 / 32)
    via_guard = guard.loop_of(axis, 1 / 32)
    for f in dataclasses.fields(Loop):
        assert np.array_equal(getattr(via_guard, f.name), getattr(loop, f.name)), f.name
    # asymmetric table: the local gradient at 0 is the mean slope, not gradient_n_per_m
    assert float(loop.k) == pytest.approx(2000.0)
    assert float(model.loop_of(axis, 1 / 32, position_m=0.05).k) == pytest.approx(3000.0)
    assert float(loop.k1) == pytest.approx(axis.bob_weight_n_per_rad)


def test_guard_checks_the_compensated_mode() -> None:
    designs = guard.check_compensated(load_profile("dms-pitch"))
    assert len(designs) == 1 and compensated.stick_mode(designs[0]).zeta == pytest.approx(0.7)
    weak = load_profile("dms-pitch").replace_axes(hardware_damping_n_s_per_m=20.0)
    with pytest.raises(StabilityError, match=r"axis pitch \(gradient 1751.26 N/m\): compensated law refused"):
        guard.check_compensated(weak)


def test_guard_checks_every_gradient_of_a_table() -> None:
    base = load_profile("dms-pitch")
    ok = base.replace_axes(gradient_table=((-0.1, -200.0), (0.0, 0.0), (0.1, 200.0)))
    guard.check_compensated(ok)
    # a steep end segment (40 x the centre gradient) cannot be compensated at T = 1/32
    steep = base.replace_axes(gradient_table=(
        (-0.1, -175.0), (0.0, 0.0), (0.1, 175.0), (0.12, 1575.0)))
    with pytest.raises(StabilityError, match=r"\(gradient 35875 N/m\): .*Nyquist"):
        guard.check_compensated(steep)
