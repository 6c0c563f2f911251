"""The bus budget (issue 14): each message at the rate its content needs, a start-up
load check, and the simulated world's loader-rate traces unchanged by it."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
from pathlib import Path

import pytest

from loader_rt.bus import read_log
from loader_rt.cli import main
from loader_rt.codec import Codec, Contract, frame_bits
from loader_rt.config import (
    MAX_DEFAULT_STATE_PERIOD_S,
    Profile,
    load_profile,
    state_frames,
    state_period_s,
    state_samples,
)
from loader_rt.errors import CodecError, ConfigError
from loader_rt.messages import Axis, CommandMode, FeelConfig, GradientCommand, LoaderState
from loader_rt.rates import configured_budget
from loader_rt.runtime.budget import check_budget
from loader_rt.runtime.daemon import Daemon, RunOptions


def _three(**changes: float) -> Profile:
    """The three-axis profile with loader fields (``loader_*``) and top-level fields changed."""
    base = load_profile("three-axis-1khz")
    loader = {k[7:]: v for k, v in changes.items() if k.startswith("loader_")}
    top = {k: v for k, v in changes.items() if not k.startswith("loader_")}
    return base.replace(loader=dataclasses.replace(base.loader, **loader), **top)


def _sim(profile: Profile, tmp_path: Path | None = None, **options: object) -> Daemon:
    log = None if tmp_path is None else tmp_path / "run.blf"
    opts = RunOptions(sim=True, simulated_clock=True, duration_s=1.5, pilot="step:20",
                      log_path=log, **options)  # type: ignore[arg-type]
    daemon = Daemon(profile, opts, say=lambda _text: None)
    asyncio.run(daemon.run())
    return daemon


# --------------------------------------------------------------------------- the load
def _by_hand(profile: Profile, *, worst: bool) -> float:
    """Bits per second of the three-axis gradient profile, counted here message by message."""
    b8, b4, b2 = (frame_bits(n, worst_case=worst) for n in (8, 4, 2))
    state_hz = 1 / profile.loader.state_period_s
    grad_hz = 1 / profile.gradient_min_period_s
    per_axis = b8 * state_hz + b8 * grad_hz + b4 * 100 + b2 * 50  # + centre 10 ms, control 20
    return (3 * per_axis + b8 * 100 + b8 * 1) / 1e6  # FeelTiming 10 ms, FeelConfig 1 s


def test_three_axes_at_1khz_gradient_fit_in_30_percent_worst_case() -> None:
    profile = load_profile("three-axis-1khz")
    budget = configured_budget(profile, Contract())
    assert budget.worst == pytest.approx(_by_hand(profile, worst=True), rel=1e-12)
    assert budget.typical == pytest.approx(_by_hand(profile, worst=False), rel=1e-12)
    assert budget.worst <= 0.30
    assert budget.worst == pytest.approx(0.255885, abs=1e-9)  # 255885 bit/s by hand
    # two cockpits (six axes) on one bus stay below the default limit
    assert 2 * budget.worst < profile.bus.load_limit


def test_old_contract_rates_reproduce_the_issue_figures() -> None:
    # every message at 1 kHz as before the budget: 71.0 % typical, 86.3 % worst case
    old = _three(loader_state_period_s=0.001, gradient_min_period_s=0.0)
    budget = configured_budget(old, Contract())
    assert (round(100 * budget.typical, 1), round(100 * budget.worst, 1)) == (71.0, 86.3)


def test_start_up_check_refuses_an_overloaded_bus_in_one_line() -> None:
    old = _three(loader_state_period_s=0.001, gradient_min_period_s=0.0)
    with pytest.raises(ConfigError) as err:
        check_budget(old)
    text = str(err.value)
    assert "\n" not in text
    assert "86.3 % worst case" in text and "71.0 % typical" in text and "80 %" in text
    # the largest contributors: the 8-byte frames at 1 kHz, 13.5 % each
    assert "13.5 %" in text and ("GradientCmd_" in text or "LoaderState_" in text)
    # the limit is configurable
    tight = _three(bus=dataclasses.replace(load_profile("three-axis-1khz").bus, load_limit=0.2))
    with pytest.raises(ConfigError, match=r"25\.6 % worst case .* bus.load_limit 20 %"):
        check_budget(tight)


def test_cli_refuses_the_overloaded_configuration_exit_2(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    text = (Path(__file__).parents[1] / "loader_rt" / "profiles" / "three-axis-1khz.toml"
            ).read_text("utf-8")
    text = text.replace("state_period_s = 0.004", "state_period_s = 0.001")
    text = text.replace("gradient_min_period_s = 0.004", "gradient_min_period_s = 0.0")
    path = tmp_path / "old.toml"
    path.write_text(text, "utf-8")
    assert main(["run", "--sim", "--config", str(path), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "86.3 % worst case" in err and "Traceback" not in err


def test_run_summary_prints_the_configured_load() -> None:
    profile = load_profile("three-axis-1khz")
    daemon = _sim(profile)
    assert daemon.summary is not None
    block = daemon.summary["bus_load"]
    assert block["worst_percent"] == pytest.approx(25.59, abs=0.005)
    assert block["typical_percent"] == pytest.approx(21.09, abs=0.005)
    assert block["messages"]["LoaderState_Pitch"]["period_ms"] == pytest.approx(4.0)
    assert block["messages"]["GradientCmd_Yaw"]["period_ms"] == pytest.approx(4.0)
    assert "ForceCmd_Pitch" not in block["messages"]  # not streamed in gradient mode


# --------------------------------------------------------------------------- config rules
@pytest.mark.parametrize(("changes", "match"), [
    (dict(loader_state_period_s=0.0025), "whole number of loader samples"),
    (dict(loader_state_period_s=0.003, period_s=0.002), "divide one another"),
    (dict(loader_state_period_s=0.03), "half of state_timeout_s"),
    (dict(gradient_refresh_s=0.06), r"watchdog_timeout_s 0\.1 s must be at least 2 x"),
    (dict(gradient_min_period_s=0.03), "must not exceed gradient_refresh_s"),
], ids=["not-whole-samples", "not-on-frames", "slower-than-supervision", "watchdog-margin",
        "min-above-refresh"])
def test_rate_rules_are_one_line_config_errors(changes: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        _three(**changes)


def test_watchdog_margin_follows_the_refresh() -> None:
    ok = _three(gradient_refresh_s=0.05)  # 2 x 50 ms = the 100 ms watchdog: allowed
    assert ok.gradient_refresh_s == 0.05
    longer = _three(gradient_refresh_s=0.06, loader_watchdog_timeout_s=0.12)
    assert longer.loader.watchdog_timeout_s == 0.12


def test_default_state_period_is_one_per_frame_at_most_5_ms_on_frame_instants() -> None:
    for name in ("dms-pitch", "f5e-pitch", "t38-pitch"):
        p = load_profile(name)
        s = state_period_s(p)
        assert s <= MAX_DEFAULT_STATE_PERIOD_S
        assert (p.period_s / s) == pytest.approx(round(p.period_s / s))  # on frame instants
        assert state_samples(p) * p.loader.sample_period_s == pytest.approx(s)
        assert state_frames(p) == 1
    one_khz = _three(loader_state_period_s=0.0)
    assert state_period_s(one_khz) == 0.001
    # legacy needs a state every frame: a longer period is clipped to T there
    legacy = _three(mode=CommandMode.LEGACY)
    assert state_period_s(legacy) == legacy.period_s


def test_switching_to_legacy_with_slow_states_is_refused() -> None:
    with pytest.raises(ConfigError, match="state every frame"):
        Daemon(load_profile("three-axis-1khz"),
               RunOptions(sim=True, simulated_clock=True, switch_mode_at_s=1.0))


# --------------------------------------------------------------------------- on the bus
def test_three_axis_traffic_follows_the_budget(tmp_path: Path) -> None:
    profile = load_profile("three-axis-1khz")
    daemon = _sim(profile, tmp_path)
    assert daemon.loop is not None and daemon.summary is not None
    codec = Codec()
    frames = list(read_log(tmp_path / "run.blf"))
    for axis in Axis:
        states = [f.timestamp for f in frames
                  if f.arbitration_id == codec.frame_id(LoaderState, axis)]
        grads = [f.timestamp for f in frames
                 if f.arbitration_id == codec.frame_id(GradientCommand, axis)]
        gaps = [b - a for a, b in itertools.pairwise(states)]
        assert max(abs(g - 0.004) for g in gaps) < 2e-6
        ggaps = [b - a for a, b in itertools.pairwise(grads)]
        assert min(ggaps) > 0.004 - 2e-6 and max(ggaps) < 0.020 + 2e-6
        # on change: far fewer gradient commands than frames once the fade-in is done
        assert len(grads) < daemon.loop.frames / 4
    # the announcement declares the consumption rate
    configs = [codec.decode(f.arbitration_id, bytes(f.data)) for f in frames
               if f.arbitration_id == codec.frame_id(FeelConfig)]
    assert configs and all(isinstance(c, FeelConfig) and c.state_period_s == pytest.approx(0.004)
                           for c in configs)
    # no NONEWDATA resynchronisation and no stale state at a state rate below the frame
    # rate: only the start-up INITIAL/SYNC frames (3 per axis), no rx error at all
    assert daemon.summary["rx_errors"] == {}
    assert daemon.summary["rx_info"].get("syncing") == 9
    assert all(a.stale == 0 for a in daemon.loop.axes.values())
    assert all(a.sup.attempts == 0 for a in daemon.loop.axes.values())


def test_loader_rate_traces_are_bit_identical_to_decoding_every_state_frame(
        tmp_path: Path) -> None:
    """The plant-side trace against the old path: a state frame of every sample, decoded."""
    base = load_profile("dms-pitch")
    every = base.replace(loader=dataclasses.replace(
        base.loader, state_period_s=base.loader.sample_period_s))
    daemon = _sim(every, tmp_path)
    assert daemon.world is not None
    trace = daemon.world.traces[Axis.PITCH]
    codec = Codec()
    state_id = codec.frame_id(LoaderState, Axis.PITCH)
    decoded = [codec.decode(f.arbitration_id, bytes(f.data)) for f in read_log(tmp_path / "run.blf")
               if f.arbitration_id == state_id]
    assert len(decoded) == len(trace.time_s) > 1000
    assert all(isinstance(m, LoaderState) for m in decoded)
    assert list(trace.position_m) == [m.position_m for m in decoded]  # type: ignore[union-attr]
    assert list(trace.force_n) == [m.force_n for m in decoded]  # type: ignore[union-attr]
    assert max(abs(p) for p in trace.position_m) > 1e-3  # the step moved the stick
    # and the default state rate (one per 4 samples) leaves the trace unchanged
    default = _sim(base)
    assert default.world is not None
    again = default.world.traces[Axis.PITCH]
    assert list(again.time_s) == list(trace.time_s)
    assert list(again.position_m) == list(trace.position_m)
    assert list(again.force_n) == list(trace.force_n)


def test_quantiser_saturates_like_the_encoder() -> None:
    codec = Codec()
    q = codec.quantiser(LoaderState, "force_n", Axis.PITCH)
    for x in (0.0, 0.024, 0.026, -0.026, 123.456, 799.99, 900.0, -1e9, float("inf")):
        arb, data = codec.encode(LoaderState(Axis.PITCH, 0.0, 0.0, x, False,
                                             CommandMode.LEGACY, False, False), clip=True)
        msg = codec.decode(arb, data)
        assert isinstance(msg, LoaderState) and q(x) == msg.force_n
    with pytest.raises(CodecError, match="no numeric field"):
        codec.quantiser(LoaderState, "engaged", Axis.PITCH)
