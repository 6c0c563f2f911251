"""Table I of the paper (brief section 4), row by row, and the basic model facts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loader_rt.analysis import (
    Loop,
    closed_loop_poles,
    coefficients,
    is_stable,
    paper,
    step_response,
)

# (b, continuous, recursive T=1/32, recursive T=1/16); None = Unstable, "" = blank in the paper.
TABLE_I = [
    (59.835, 1.07, None, ""),
    (68.445, 1.02, 1.90, ""),
    (85.520, 1.0, 1.63, ""),
    (102.595, 1.0, 1.44, None),
    (119.669, 1.0, 1.29, 1.99),
    (136.890, 1.0, 1.19, 1.81),
    (153.965, 1.0, 1.12, 1.65),
    (171.040, 1.0, 1.07, 1.52),
    (188.114, 1.0, 1.03, 1.41),
    (205.189, 1.0, 1.01, 1.33),
]


@pytest.fixture(scope="module")
def table() -> paper.TableOne:
    return paper.table_one()


def _cells() -> list[tuple[str, int, float | None]]:
    cells: list[tuple[str, int, float | None]] = []
    for i, (_b, _c, r32, r16) in enumerate(TABLE_I):
        cells.append(("T32", i, r32))
        if r16 != "":
            cells.append(("T16", i, r16))  # type: ignore[arg-type]
    return cells


@pytest.mark.parametrize(("column", "row", "expected"), _cells(),
                         ids=lambda v: str(v))
def test_recursive_columns_match_table_one(table: paper.TableOne, column: str, row: int,
                                           expected: float | None) -> None:
    peaks = table.recursive_32 if column == "T32" else table.recursive_16
    stable = table.stable_32 if column == "T32" else table.stable_16
    if expected is None:
        assert not stable[row], "the paper reports this row Unstable"
        assert math.isnan(peaks[row])
    else:
        assert stable[row]
        assert peaks[row] == pytest.approx(expected, abs=0.01)


def test_the_toolkit_finds_fifteen_stable_cells_where_the_paper_prints_numbers(
        table: paper.TableOne) -> None:
    """The toolkit's own stability verdicts (eigenvalues of the sampled loop), not the
    transcription: stable with a finite peak in exactly the 15 cells the paper prints a
    number in, unstable in the 2 it marks Unstable (the blank cells are not judged)."""
    computed = {("T32", i): (bool(table.stable_32[i]), table.recursive_32[i])
                for i in range(len(TABLE_I))}
    computed |= {("T16", i): (bool(table.stable_16[i]), table.recursive_16[i])
                 for i in range(len(TABLE_I))}
    stable_numeric = [k for k, (ok, peak) in computed.items()
                      if ok and math.isfinite(peak) and k in _printed(numbers=True)]
    unstable = [k for k, (ok, peak) in computed.items() if not ok and math.isnan(peak)]
    assert len(stable_numeric) == 15
    assert set(_printed(numbers=False)) <= set(unstable)
    assert len(_printed(numbers=False)) == 2


def _printed(*, numbers: bool) -> list[tuple[str, int]]:
    """The cells the paper prints a number in (or marks Unstable)."""
    return [(col, i) for col, i, v in _cells() if (v is not None) is numbers]


@pytest.mark.parametrize("row", range(1, 10), ids=lambda i: f"b={TABLE_I[i][0]}")
def test_continuous_column_matches_table_one(table: paper.TableOne, row: int) -> None:
    assert table.continuous[row] == pytest.approx(TABLE_I[row][1], abs=0.01)


def test_continuous_first_row_is_the_exact_second_order_overshoot(table: paper.TableOne) -> None:
    # The paper prints 1.07 for b = 59.835 (zeta = 0.700); the exact all-analog
    # peak is 1 + exp(-pi zeta / sqrt(1 - zeta^2)) = 1.046. We keep the exact
    # value (a known discrepancy of the paper's table, reported to the lead).
    zeta = 59.835 / (2 * math.sqrt(1751.26 * 1.042))
    exact = 1 + math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert table.continuous[0] == pytest.approx(exact, abs=2e-4)
    assert abs(table.continuous[0] - 1.07) < 0.03


def test_recursion_matches_brief_formulas_by_hand() -> None:
    # The brief's recursion written out in plain Python for one point.
    m, b, k, t = 1.042, 136.89, 1751.26, 1 / 32
    a3 = math.exp(-b * t / m)
    a1 = (1 - a3) / b
    a2 = (t - m * a1) / b
    x, v, xp = 0.0, 0.0, 0.0
    xs = []
    for _ in range(50):
        xs.append(x)
        u = 1 - k * xp
        xp = x
        x, v = x + m * a1 * v + a2 * u, a3 * v + a1 * u
    got = step_response(Loop(m, b, k, t), 50).position
    np.testing.assert_allclose(got, np.array(xs) * k, rtol=1e-12, atol=1e-12)
    c = coefficients(Loop(m, b, k, t))
    assert float(c.a1) == pytest.approx(a1, rel=1e-13)
    assert float(c.a2) == pytest.approx(a2, rel=1e-10)


def test_zero_lag_means_delta_e_is_k2_times_previous_x() -> None:
    # tau = 0 with bob weight must equal the gradient K + K1 K2 applied to x[n-1].
    with_bob = Loop(1.042, 150.0, 1751.26, 1 / 32, bob_weight_n_per_rad=48.93,
                    gearing_rad_per_m=3.2808, actuator_lag_s=0.0)
    folded = Loop(1.042, 150.0, 1751.26 + 48.93 * 3.2808, 1 / 32)
    np.testing.assert_allclose(step_response(with_bob, 300).position,
                               step_response(folded, 300).position, rtol=1e-10, atol=1e-12)


def test_unstable_rows_really_diverge_and_stable_ones_settle() -> None:
    loop = Loop(1.042, np.array([59.835, 68.445]), 1751.26, 1 / 32)
    y = step_response(loop, 3000).position
    assert not np.isfinite(y[0, -1]) or abs(y[0, -1]) > 1e3
    assert abs(y[1, -1] - 1.0) < 1e-6
    assert list(is_stable(loop)) == [False, True]
    assert np.max(np.abs(closed_loop_poles(loop)[0])) > 1.0
