from __future__ import annotations

import math
from pathlib import Path

import pytest

from loader_rt.config import load_config, load_profile, profile_names
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode


def test_builtin_profiles_load() -> None:
    assert {"dms-pitch", "f5e-pitch", "three-axis-1khz"} <= set(profile_names())
    for name in profile_names():
        p = load_profile(name)
        assert p.name == name
        assert p.axes


def test_dms_pitch_is_the_paper() -> None:
    p = load_profile("dms-pitch")
    a = p.axis(Axis.PITCH)
    assert p.period_s == 1 / 32
    assert p.mode is CommandMode.LEGACY
    assert a.mass_kg == pytest.approx(14.5939 / 14, rel=1e-3)
    assert a.gradient_n_per_m == pytest.approx(120 * 14.5939, rel=1e-4)
    # brief section 3: omega_c = 40.99 rad/s
    assert a.omega_c_rad_per_s == pytest.approx(40.99, abs=0.01)


def test_f5e_bob_weight_gain() -> None:
    a = load_profile("f5e-pitch").axis(Axis.PITCH)
    # K1 = K_b C2 = 44.48 * 1.1 = 48.93 N/rad (brief section 3)
    assert a.bob_weight_n_per_rad == pytest.approx(48.93, abs=0.01)


def test_unknown_profile_names_choices() -> None:
    with pytest.raises(ConfigError, match="dms-pitch"):
        load_profile("nope")


@pytest.mark.parametrize(
    ("snippet", "match"),
    [
        ("period_s = 0\n[axes.pitch]\nmass_kg=1\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1",
         "period_s"),
        ("period_s = 0.01\n[axes.pitch]\nmass_kg=-1\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1",
         "axes.pitch.mass_kg"),
        ("period_s = 0.01\n[axes.pitch]\nmass_kg=1\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1\nbogus=3",
         "bogus"),
        ("period_s = 0.01\n[axes.wing]\nmass_kg=1\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1",
         "wing"),
        ("period_s = 0.01\nmode='fast'\n[axes.pitch]\nmass_kg=1\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1",
         "mode"),
        ("period_s = 0.01\n[axes.pitch]\nmass_kg='heavy'\nhardware_damping_n_s_per_m=1\ngradient_n_per_m=1",
         "mass_kg"),
        ("period_s = = 1", "invalid TOML"),
    ],
    ids=["zero-period", "negative-mass", "unknown-key", "unknown-axis", "bad-mode", "string", "toml"],
)
def test_bad_config_refused_naming_the_key(tmp_path: Path, snippet: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(snippet)
    with pytest.raises(ConfigError, match=match):
        load_config(f)


def test_replace_revalidates() -> None:
    p = load_profile("dms-pitch")
    assert p.replace(period_s=1 / 16).period_s == 1 / 16
    with pytest.raises(ConfigError):
        p.replace_axes(mass_kg=math.nan)
