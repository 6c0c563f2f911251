"""Pilot input models and their text syntax."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.errors import ConfigError
from loader_rt.plant.dynamics import ZERO_PILOT
from loader_rt.plant.pilot import (
    Chirp,
    RecordedProfile,
    Sine,
    Step,
    parse_input,
    read_profile_csv,
)

finite = st.floats(min_value=-500, max_value=500, allow_nan=False).filter(lambda v: v != 0)


@pytest.mark.parametrize(
    ("spec", "want"),
    [("step:20", Step(20.0, 0.0)), ("step:-5.5@0.012", Step(-5.5, 0.012)),
     ("sine:10@1.0", Sine(10.0, 1.0)), ("chirp:10@0.1-5:20", Chirp(10.0, 0.1, 5.0, 20.0)),
     ("none", ZERO_PILOT), (" STEP:3 ", Step(3.0, 0.0))],
    ids=["step", "step-offset", "sine", "chirp", "none", "case-and-space"],
)
def test_parse_input_builds_the_model(spec: str, want: object) -> None:
    assert parse_input(spec) == want


def test_async_step_uses_the_callers_instant() -> None:
    assert parse_input("step:20@async", async_time_s=0.015625) == Step(20.0, 0.015625,
                                                                       asynchronous=True)
    with pytest.raises(ConfigError, match="@async needs the frame timing"):
        parse_input("step:20@async")


@pytest.mark.parametrize(
    ("spec", "needle"),
    [("step:abc", "step amplitude (N) must be a number, got 'abc'"),
     ("step:5@-1", "step time must be >= 0"),
     ("sine:10", "expected sine:AMPLITUDE_N@FREQUENCY_HZ"),
     ("sine:10@0", "sine frequency must be positive"),
     ("chirp:10@1-5", "expected chirp:AMPLITUDE_N@F0_HZ-F1_HZ:DURATION_S"),
     ("chirp:10@1-5:0", "chirp duration must be positive"),
     ("step:inf", "step amplitude (N) must be finite"),
     ("ramp:3", "unknown kind 'ramp'"),
     ("step", "expected none, step:A[@T]"),
     ("csv:/nonexistent/profile.csv", "cannot read")],
    ids=["nan-amp", "neg-time", "sine-no-freq", "sine-zero", "chirp-short", "chirp-zero-dur",
         "inf", "unknown", "no-args", "csv-missing"],
)
def test_parse_errors_are_one_line_naming_the_problem(spec: str, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_input(spec)
    text = str(info.value)
    assert needle in text and "\n" not in text


@given(amp=finite, t_step=st.floats(min_value=0, max_value=10), dt=st.floats(1e-9, 1.0))
def test_step_is_zero_before_and_amplitude_from_its_instant(
    amp: float, t_step: float, dt: float
) -> None:
    s = parse_input(f"step:{amp!r}@{t_step!r}")
    assert s.force_n(t_step) == amp and s.left_force_n(t_step) == 0.0
    before = t_step - dt
    if before < t_step:
        assert s.force_n(before) == 0.0 and s.left_force_n(before) == 0.0
    assert s.force_n(t_step + dt) == amp
    assert s.breaks(t_step - dt, t_step + dt) == (t_step,)
    assert not s.constant_between(t_step - dt, t_step + dt)
    assert s.constant_between(t_step, t_step + dt)


@given(amp=finite, f=st.floats(0.01, 50), t=st.floats(0, 100))
def test_sine_shape(amp: float, f: float, t: float) -> None:
    s = parse_input(f"sine:{amp!r}@{f!r}")
    assert s.force_n(t) == pytest.approx(amp * math.sin(2 * math.pi * f * t), abs=1e-9 * abs(amp))
    assert abs(s.force_n(t)) <= abs(amp)


def test_chirp_sweeps_its_frequency_and_ends_at_zero() -> None:
    c = Chirp(10.0, 1.0, 5.0, 4.0)
    # instantaneous frequency f0 + (f1 - f0) t / D: count zero crossings in [0, 4) s
    ts = [i * 1e-4 for i in range(40000)]
    values = [c.force_n(t) for t in ts]
    crossings = sum(1 for a, b in itertools.pairwise(values) if a * b < 0)
    assert crossings == pytest.approx(2 * (1.0 + 5.0) / 2 * 4.0, abs=1)  # 2 per cycle, mean 3 Hz
    assert c.force_n(4.0) == 0.0 and c.force_n(10.0) == 0.0
    assert c.breaks(3.9, 4.1) == (4.0,)
    assert max(abs(v) for v in values) <= 10.0


def test_recorded_profile_interpolates_and_holds(tmp_path: Path) -> None:
    path = tmp_path / "pull.csv"
    path.write_text("time_s,force_n\n0.0,0\n0.5,10\n1.0,-10\n", "utf-8")
    p = parse_input(f"csv:{path}")
    assert isinstance(p, RecordedProfile)
    assert p.force_n(0.25) == pytest.approx(5.0)
    assert p.force_n(0.75) == pytest.approx(0.0)
    assert p.force_n(5.0) == -10.0 and p.force_n(-1.0) == 0.0
    assert p.constant_between(1.0, 3.0) and not p.constant_between(0.2, 0.3)
    # columns by name, in any order; relative paths against base_dir
    (tmp_path / "swap.csv").write_text("force_n,time_s\n3,0\n5,2\n", "utf-8")
    q = parse_input("csv:swap.csv", base_dir=tmp_path)
    assert q.force_n(1.0) == pytest.approx(4.0)


@pytest.mark.parametrize(
    ("text", "needle"),
    [("time_s,force_n\n0,1\n0,2\n", "strictly increasing"),
     ("time,f\n0,1\n", "header must name time_s and force_n"),
     ("time_s,force_n\n0,x\n", "row 2: need numeric"),
     ("", "no rows")],
    ids=["not-increasing", "bad-header", "bad-number", "empty"],
)
def test_recorded_profile_errors(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text, "utf-8")
    with pytest.raises(ConfigError, match=needle):
        read_profile_csv(path)


@given(st.lists(st.tuples(st.floats(0, 100), st.floats(-500, 500)), min_size=2, max_size=20,
                unique_by=lambda p: p[0]))
def test_recorded_profile_stays_within_its_samples(points: list[tuple[float, float]]) -> None:
    points.sort()
    p = RecordedProfile(tuple(t for t, _ in points), tuple(f for _, f in points))
    lo, hi = min(f for _, f in points), max(f for _, f in points)
    for t, f in points:
        assert p.force_n(t) == pytest.approx(f)
    for i in range(50):
        t = points[0][0] + (points[-1][0] - points[0][0]) * i / 49
        assert lo - 1e-9 <= p.force_n(t) <= hi + 1e-9


@pytest.mark.parametrize("spec", ["step:20@async", "step:20@ASYNC", "step:20@ async",
                                  "step:20@Async ", " step:20@async"])
def test_async_step_is_parsed_once_whatever_the_case_and_spacing(spec: str) -> None:
    """Issue 19's defect: ``@ASYNC`` ran async but was reported sync, ``@ async`` ran sync.
    The flag comes from the one parse, and the run reports what it ran."""
    from loader_rt.plant.pilot import Step

    step = parse_input(spec, async_time_s=0.25)
    assert isinstance(step, Step) and step.asynchronous and step.t_step_s == 0.25
    import asyncio

    from loader_rt.config import load_profile
    from loader_rt.runtime.daemon import RunOptions, run

    summary = asyncio.run(run(load_profile("dms-pitch"), RunOptions(
        sim=True, simulated_clock=True, duration_s=1.5, pilot=spec), say=lambda text: None))
    pitch = summary["axes"]["pitch"]
    assert pitch["case"] == "async"
    frame = load_profile("dms-pitch").period_s
    assert (pitch["step_time_s"] / frame) % 1 == pytest.approx(0.5, abs=0.05)  # between frames


def test_a_timed_step_is_sync() -> None:
    from loader_rt.plant.pilot import Step

    step = parse_input("step:20@0.5", async_time_s=0.25)
    assert isinstance(step, Step) and not step.asynchronous and step.t_step_s == 0.5
