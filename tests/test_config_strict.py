"""Strict configuration: TOML types, physical ranges, bounded reads, one path for flags."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from loader_rt.cli import main as cli_main
from loader_rt.config import (
    FLAGS,
    MAX_CONFIG_BYTES,
    MAX_INNER_STEPS_PER_S,
    RANGES,
    TEXTS,
    AxisConfig,
    BusConfig,
    LoaderConfig,
    Profile,
    SupervisionSettings,
    load_config,
    load_profile,
)
from loader_rt.errors import ConfigError

BASE = """\
period_s = 0.001
{top}
[axes.pitch]
mass_kg = 1.0
hardware_damping_n_s_per_m = 10.0
gradient_n_per_m = 1000.0
{axis}
[loader]
sample_period_s = 0.001
{loader}
[bus]
interface = "virtual"
{bus}
"""


def _write(tmp_path: Path, *, top: str = "", axis: str = "", loader: str = "",
           bus: str = "") -> Path:
    f = tmp_path / "hostile.toml"
    f.write_text(BASE.format(top=top, axis=axis, loader=loader, bus=bus))
    return f


HOSTILE = [
    # (section, line, the key the one-line error must name)
    ("loader", "watchdog_timeout_s = 1e308", "loader.watchdog_timeout_s"),
    ("top", "state_timeout_s = 1e308", "state_timeout_s"),
    ("loader", "transport_delay_s = 1e308", "loader.transport_delay_s"),
    ("loader", "e2e_failure_limit = 99999999999", "loader.e2e_failure_limit"),
    ("top", "fade_out_s = 1e308", "fade_out_s"),
    ("loader", "fade_in_s = inf", "loader.fade_in_s"),
    ("loader", "inner_rate_hz = 1e12", "loader.inner_rate_hz"),
    ("loader", "ideal_continuous = \"false\"", "loader.ideal_continuous"),
    ("loader", "ideal_continuous = 0", "loader.ideal_continuous"),
    ("loader", "e2e_failure_limit = 2.9", "loader.e2e_failure_limit"),
    ("loader", "e2e_failure_limit = true", "loader.e2e_failure_limit"),
    ("loader", "e2e_failure_limit = 0", "loader.e2e_failure_limit"),
    ("loader", "watchdog_timeout_s = nan", "loader.watchdog_timeout_s"),
    ("loader", "safe_gradient_n_per_m = -1", "loader.safe_gradient_n_per_m"),
    ("bus", "kwargs = 5", "bus.kwargs"),
    ("bus", "bitrate = 1e6", "bus.bitrate"),
    ("bus", "fd = \"yes\"", "bus.fd"),
    ("bus", "channel = 7", "bus.channel"),
    ("top", "name = 3", "name"),
    ("top", "mode = 1", "mode"),
    ("axis", "travel_m = true", "axes.pitch.travel_m"),
    ("axis", "stop_gradient_n_per_m = 1e300", "axes.pitch.stop_gradient_n_per_m"),
    ("axis", "force_limit_n = inf", "axes.pitch.force_limit_n"),
    ("axis", "gradient_table = [[0.0, 1.0], [0.1, nan]]", "axes.pitch.gradient_table"),
    ("axis", "gradient_table = [[0.0, 1.0], [0.1]]", "axes.pitch.gradient_table"),
    # supervision limits that would configure the supervision away (issue 18)
    ("loader", "command_step_limit_n = 1e5", "loader.command_step_limit_n"),
    ("loader", "e2e_failure_limit = 1000", "loader.e2e_failure_limit"),
    ("loader", "max_gradient_n_per_m = 1e6", "loader.max_gradient_n_per_m"),
    ("loader", "max_damping_n_s_per_m = 1e5", "loader.max_damping_n_s_per_m"),
    ("loader", "safe_gradient_n_per_m = 0", "loader.safe_gradient_n_per_m"),
    ("loader", "safe_damping_n_s_per_m = 0", "loader.safe_damping_n_s_per_m"),
    ("loader", "implausible_limit = 1000", "loader.implausible_limit"),
    ("loader", "max_force_rate_n_per_s = 0", "loader.max_force_rate_n_per_s"),
    ("loader", "max_force_rate_n_per_s = 1e5", "loader.max_force_rate_n_per_s"),
    ("loader", "centring_speed_m_per_s = 0", "loader.centring_speed_m_per_s"),
    ("loader", "disengage_force_limit_n = 500", "loader.disengage_force_limit_n"),
    ("loader", "latch_fade_s = -1", "loader.latch_fade_s"),
]


@pytest.mark.parametrize(("section", "line", "key"), HOSTILE,
                         ids=[f"{s}:{line}" for s, line, _ in HOSTILE])
def test_hostile_config_is_refused_naming_file_and_key(tmp_path: Path, section: str,
                                                       line: str, key: str) -> None:
    f = _write(tmp_path, **{section: line})
    with pytest.raises(ConfigError) as err:
        load_config(f)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{f}: ")
    assert key in text


def test_integer_and_flag_kinds_accept_the_right_toml_types(tmp_path: Path) -> None:
    f = _write(tmp_path, loader="e2e_failure_limit = 14\nideal_continuous = true",
               bus="bitrate = 500000\nfd = false\nkwargs = { receive_own_messages = true }")
    p = load_config(f)
    assert p.loader.e2e_failure_limit == 14 and p.loader.ideal_continuous is True
    assert p.bus.bitrate == 500000 and p.bus.kwargs == (("receive_own_messages", True),)
    # a TOML integer is a fine float, and comes out a float
    g = _write(tmp_path, loader="watchdog_timeout_s = 1")
    assert load_config(g).loader.watchdog_timeout_s == 1.0
    assert isinstance(load_config(g).loader.watchdog_timeout_s, float)


def _bounds_cases() -> list[tuple[str, float, bool]]:
    """Each finite bound of every range: on it (allowed unless open) and just outside."""
    out = []
    for key, r in RANGES.items():
        for bound, open_, outward in ((r.lo, r.lo_open, -1), (r.hi, r.hi_open, +1)):
            if not math.isfinite(bound):
                continue
            step = 1 if r.integer else max(abs(bound), 1.0) * 1e-6
            out.append((key, bound, not open_))
            out.append((key, bound + outward * step, False))
    return out


def _profile_with(key: str, value: float) -> Profile:
    # one axis for the inner rate (its steps per second are summed over the axes)
    base = load_profile("dms-pitch" if key == "loader.inner_rate_hz" else "three-axis-1khz")
    if key == "loader.inner_rate_hz":
        return base.replace(loader=dataclasses.replace(base.loader, inner_rate_hz=value))
    # keep cross-field rules out of the way of the range under test
    base = base.replace(loader=dataclasses.replace(base.loader, inner_rate_hz=1000.0))
    if RANGES[key].integer:
        value = int(value)
    section, _, name = key.rpartition(".")
    # the bus-budget rates: a long state period needs a long state timeout, a long
    # gradient refresh a long watchdog (config._validate_rates)
    if name in ("state_period_s", "gradient_refresh_s", "gradient_min_period_s"):
        base = base.replace(state_timeout_s=1.0, gradient_refresh_s=0.5, loader=dataclasses.replace(
            base.loader, watchdog_timeout_s=1.0, state_period_s=0.0))
    if section == "":
        return base.replace(**{name: value})
    if section == "loader":
        lc = base.loader
        if name.startswith("safe_"):  # the safe law must stay inside the plausibility limits
            lc = dataclasses.replace(lc, max_gradient_n_per_m=25_000.0, max_damping_n_s_per_m=2_500.0)
        if name.startswith("max_"):
            lc = dataclasses.replace(lc, safe_gradient_n_per_m=1e-9, safe_damping_n_s_per_m=1e-9)
        return base.replace(loader=dataclasses.replace(lc, **{name: value}))
    if section == "supervision":
        return base.replace(supervision=dataclasses.replace(base.supervision, **{name: value}))
    if section == "bus":
        fd = {"fd": True} if name == "data_bitrate" else {}  # (a data phase is CAN FD's)
        return base.replace(bus=dataclasses.replace(base.bus, **{name: value}, **fd))
    changes: dict[str, float] = {name: value}
    if name == "dead_band_m":
        changes["travel_m"] = 2.0
    return base.replace_axes(**changes)


@pytest.mark.parametrize(("key", "value", "ok"), _bounds_cases(),
                         ids=[f"{k}={v:g}" for k, v, _ in _bounds_cases()])
def test_each_range_bound_holds_exactly(key: str, value: float, ok: bool) -> None:
    if key in ("period_s", "loader.sample_period_s") and ok and value > 0:
        # the frame period bounds the loader period and vice versa: move both
        base = load_profile("three-axis-1khz")
        lc = dataclasses.replace(base.loader, sample_period_s=value, inner_rate_hz=1.0,
                                 state_period_s=0.0)
        p = base.replace(period_s=value, loader=lc)
        assert p.period_s == value
        return
    if ok:
        _profile_with(key, value)
    else:
        with pytest.raises(ConfigError, match=key.rpartition(".")[2]):
            _profile_with(key, value)


def test_every_field_has_a_type_rule() -> None:
    """A new config field must get a row in RANGES/FLAGS/TEXTS (or be structural)."""
    structural = {"axis", "gradient_table", "mode", "axes", "loader", "bus", "kwargs",
                  "interface", "supervision", "flight", "odrive", "moteus", "cia402"}
    for cls, prefix in ((Profile, ""), (LoaderConfig, "loader."), (BusConfig, "bus."),
                        (AxisConfig, "axes."), (SupervisionSettings, "supervision.")):
        for f in dataclasses.fields(cls):
            key = f"{prefix}{f.name}"
            assert key in RANGES or key in FLAGS or key in TEXTS or f.name in structural, key


def test_inner_steps_per_sample_are_bounded() -> None:
    p = load_profile("dms-pitch")
    # 2e5 Hz is inside its range, but at a 1/32 s loader sample it is 6250 inner steps
    slow = dataclasses.replace(p.loader, sample_period_s=1 / 32, inner_rate_hz=2e5)
    with pytest.raises(ConfigError, match="inner steps per loader sample"):
        p.replace(loader=slow)
    ok = dataclasses.replace(p.loader, sample_period_s=1 / 1024, inner_rate_hz=2e5)
    assert p.replace(loader=ok).loader.inner_rate_hz == 2e5  # 196 steps per sample


def test_inner_steps_per_second_are_bounded_over_the_axes() -> None:
    """The plant integrates every axis: 3 x 100 kHz is more than this class of machine
    runs in real time (MAX_INNER_STEPS_PER_S, measured), 1 x 200 kHz is not."""
    p = load_profile("three-axis-1khz")
    fast = dataclasses.replace(p.loader, inner_rate_hz=1e5)
    with pytest.raises(ConfigError, match=r"inner_rate_hz 100000 Hz x 3 axes .* per second"):
        p.replace(loader=fast)
    ok = dataclasses.replace(p.loader, inner_rate_hz=MAX_INNER_STEPS_PER_S / 3)
    assert p.replace(loader=ok).loader.inner_rate_hz == MAX_INNER_STEPS_PER_S / 3


def test_python_overrides_take_the_same_path() -> None:
    p = load_profile("dms-pitch")
    with pytest.raises(ConfigError, match="ideal_continuous"):
        p.replace(loader=dataclasses.replace(p.loader, ideal_continuous="false"))
    with pytest.raises(ConfigError, match="e2e_failure_limit"):
        p.replace(loader=dataclasses.replace(p.loader, e2e_failure_limit=2.9))
    with pytest.raises(ConfigError, match="fade_out_s"):
        p.replace(fade_out_s=1e308)


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/urandom", "/"], ids=["zero", "urandom",
                                                                          "dir"])
def test_non_regular_files_are_refused_without_reading(path: str) -> None:
    if not os.path.exists(path):
        pytest.skip(f"{path} missing")
    with pytest.raises(ConfigError, match=r"not a regular file|cannot read"):
        load_config(path)


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        load_config(fifo)


def test_an_oversized_file_is_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * MAX_CONFIG_BYTES + "\n")
    with pytest.raises(ConfigError, match="bytes"):
        load_config(big)


def test_non_utf8_is_a_one_line_error(tmp_path: Path) -> None:
    f = tmp_path / "latin.toml"
    f.write_bytes(b"name = '\xe9'\n")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(f)


def _cli(*argv: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli_main(list(argv))
    return code, capsys.readouterr().err


def test_cli_run_config_dev_zero_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli("run", "--sim", "--config", "/dev/zero", capsys=capsys)
    assert code == 2
    assert err.count("\n") == 1 and "not a regular file" in err


def test_cli_plant_inner_rate_1e12_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli("plant", "--inner-rate", "1e12", "--duration", "0.01", capsys=capsys)
    assert code == 2
    assert err.count("\n") == 1 and "inner_rate_hz" in err


def test_cli_run_period_override_is_range_checked(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli("run", "--sim", "--period", "5", capsys=capsys)
    assert code == 2 and "period_s" in err and err.count("\n") == 1


def test_plant_with_dev_zero_config_is_refused_across_processes() -> None:
    """The real command in a subprocess: refused (it read without bound before; the
    subprocess timeout turns a hang into a failure), one line, no traceback."""
    proc = subprocess.run([sys.executable, "-m", "loader_rt", "plant", "--config", "/dev/zero"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
