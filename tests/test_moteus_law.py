"""The gradient law as moteus position-mode scales: the mapping and its inverse, the law
the controller renders equals the paper's ``K (x - x0) + b x' + F`` in the project's
sign (b = 0 included), the ceilings, and the ``[moteus]`` section's one-line refusals."""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loader_rt.config import from_dict
from loader_rt.drive_scale import DriveScale
from loader_rt.errors import ConfigError
from loader_rt.moteus.config import moteus_config
from loader_rt.moteus.law import (
    Gains,
    Scales,
    law_of,
    position_torque,
    scales,
    zero_velocity_torque,
)

GAINS = Gains(1.0, 0.08)


def base() -> dict[str, Any]:
    text = resources.files("loader_rt.profiles").joinpath("dms-pitch-moteus.toml").read_text()
    return tomllib.loads(text)


@settings(max_examples=60)
@given(k=st.floats(0, 2500), b=st.floats(0, 200), f=st.floats(-200, 200),
       x0=st.floats(-0.1, 0.1), x=st.floats(-0.15, 0.15), v=st.floats(-1, 1),
       s=st.floats(0.02, 0.08), d=st.sampled_from([1, -1]), zero=st.floats(-5, 5))
def test_the_rendered_torque_is_the_gradient_law(k: float, b: float, f: float, x0: float,
                                                 x: float, v: float, s: float, d: int,
                                                 zero: float) -> None:
    sc = DriveScale(s, d, zero)
    gains = Gains(k * s * s / (2 * math.pi) * 1.5 + 1e-6, b * s * s / (2 * math.pi) * 1.5 + 1e-6)
    got = scales(sc, gains, k, b)
    torque = position_torque(gains, position_rev=sc.turns(x0), velocity_rev_per_s=0.0,
                             feedforward_nm=sc.torque(f), kp_scale=got.kp_scale,
                             kd_scale=got.kd_scale, maximum_torque_nm=math.inf,
                             pos_rev=sc.turns(x), vel_rev_per_s=sc.turn_rate(v))
    law = k * (x - x0) + b * v + f
    assert sc.force(torque) == pytest.approx(law, rel=1e-9, abs=1e-9 * (1 + abs(k) + abs(b)))
    k2, b2 = law_of(sc, gains, got)
    assert (k2, b2) == (pytest.approx(k, rel=1e-12, abs=1e-9), pytest.approx(b, rel=1e-12,
                                                                            abs=1e-9))


def test_zero_damping_is_a_pure_spring_and_legacy_a_pure_force() -> None:
    sc = DriveScale(0.05)
    got = scales(sc, GAINS, 1751.26, 0.0)
    assert got.kd_scale == 0.0 and got.kp_scale == pytest.approx(1751.26 * 0.0025 / (2 * math.pi))
    assert scales(sc, GAINS, 0.0, 0.0) == Scales(0.0, 0.0)
    torque = position_torque(GAINS, position_rev=0.0, velocity_rev_per_s=0.0, feedforward_nm=1.5,
                             kp_scale=0.0, kd_scale=0.0, maximum_torque_nm=4.0, pos_rev=0.3,
                             vel_rev_per_s=-2.0)
    assert torque == 1.5


def test_torque_clamp_and_the_timeout_damping() -> None:
    kw: dict[str, Any] = {"position_rev": 1.0, "velocity_rev_per_s": 0.0, "feedforward_nm": 0.0,
                          "kp_scale": 1.0, "kd_scale": 0.0, "pos_rev": 0.0, "vel_rev_per_s": 0.0}
    assert position_torque(GAINS, maximum_torque_nm=0.5, **kw) == 0.5
    assert position_torque(GAINS, maximum_torque_nm=5.0, **kw) == 1.0
    assert zero_velocity_torque(0.08, 10.0, 5.0) == pytest.approx(-0.8)
    assert zero_velocity_torque(0.08, 100.0, 5.0) == -5.0


@pytest.mark.parametrize(("k", "b", "needle"), [
    (2600.0, 0.0, "above the configured kp"), (100.0, 250.0, "above the configured kd"),
    (-1.0, 0.0, ">= 0"), (math.nan, 0.0, "finite")], ids=["kp", "kd", "negative", "nan"])
def test_a_law_beyond_the_ceilings_is_refused(k: float, b: float, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        scales(DriveScale(0.05), GAINS, k, b)


def test_the_shipped_section() -> None:
    cfg = moteus_config(from_dict(base()))
    mo = next(iter(cfg.axes.values()))
    assert (mo.id, mo.can_prefix, cfg.source_id) == (1, 0, 0)
    assert mo.gains == Gains(1.0, 0.5) and mo.timeout_mode == 12


def _edit(path: str, value: Any) -> dict[str, Any]:
    d = copy.deepcopy(base())
    *keys, last = path.split(".")
    node = d
    for k in keys:
        node = node.setdefault(k, {})
    if value is None:
        del node[last]
    else:
        node[last] = value
    return d


@pytest.mark.parametrize(("path", "value", "needle"), [
    ("moteus.axes.pitch.kp_nm_per_rev", 0.5, "the feel law: K = 1751.26 N/m"),
    ("moteus.axes.pitch.kd_nm_s_per_rev", 0.05, "the safe law: b = 150 N s/m"),
    ("moteus.axes.pitch.kd_nm_s_per_rev", 0.2, "kd_scale 0.298 above kp_scale 0.119"),
    ("moteus.axes.pitch.metres_per_turn", 0.2, "beyond max_torque_nm"),
    ("moteus.axes.pitch.watchdog_timeout_s", 0.5, "longer than the profile's bound"),
    ("moteus.axes.pitch.watchdog_timeout_s", 0.04, "at least two frames"),
    ("moteus.axes.pitch.id", 0, "must be an integer 1..126"),
    ("moteus.axes.pitch.id", 127, "must be an integer 1..126"),
    ("moteus.axes.pitch.can_prefix", 8192, "can_prefix must be an integer 0..8191"),
    ("moteus.axes.pitch.timeout_mode", 15, "timeout_mode must be one of 0 (stopped), 12"),
    ("moteus.axes.pitch.direction", 2, "direction must be 1 or -1"),
    ("moteus.axes.pitch.kp_nm_per_rev", None, "kp_nm_per_rev is required"),
    ("moteus.axes.pitch.colour", "red", "colour"),
    ("moteus.source_id", 1, "is moteus.source_id, the host's own"),
    ("moteus.axes", None, "tables are required"),
    ("bus.fd", False, "[bus] fd = true is required"),
    ("loader.state_period_s", 0.0009765625, "must be the frame period"),
], ids=lambda v: str(v)[:24])
def test_bad_sections_are_refused_in_one_line(path: str, value: Any, needle: str) -> None:
    d = _edit(path, value)
    if path == "bus.fd":
        d["bus"].pop("data_bitrate")
    with pytest.raises(ConfigError) as err:
        moteus_config(from_dict(d))
    text = str(err.value)
    assert needle in text and "\n" not in text, text


def test_bus_data_bitrate_needs_fd_and_a_faster_phase() -> None:
    d = _edit("bus.fd", False)
    with pytest.raises(ConfigError, match=r"needs bus\.fd = true"):
        from_dict(d)
    with pytest.raises(ConfigError, match=r"at least bus\.bitrate"):
        from_dict(_edit("bus.data_bitrate", 500_000))
