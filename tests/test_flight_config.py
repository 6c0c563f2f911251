"""Flight configuration (loader_rt.flight.config): per-axis mapping, the link
spec, the [flight] TOML table, and one-line errors that name the key."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.errors import ConfigError
from loader_rt.flight.config import (
    AxisMapping,
    BobWeightMode,
    FlightConfig,
    LinkSpec,
    flight_config_from_dict,
    parse_link_spec,
)
from loader_rt.messages import Axis

EXAMPLE = """
[flight]
aircraft = "T38"
altitude_ft = 15000.0
airspeed_kts = 320
link = "fg:127.0.0.1:5500:5501"
owns_trim = true
bob_weight = "manoeuvre"
trim_follow_s = 20.0
stale_after_frames = 4

[flight.plausibility]
n_z_max_g = 8.0
n_z_rate_g_per_s = 12.0

[flight.axes.pitch]
control = "elevator"
travel_m = 0.12
sign = -1

[flight.axes.pitch.schedule]
over = "dynamic_pressure_pa"
at = [5000.0, 15000.0, 30000.0]
gradient_n_per_m = [900.0, 1751.26, 2600.0]

[flight.axes.roll]
travel_m = 0.1
"""


def test_the_documented_example_parses() -> None:
    cfg = flight_config_from_dict(tomllib.loads(EXAMPLE)["flight"])
    assert cfg.aircraft == "T38" and cfg.airspeed_kts == 320.0
    assert cfg.altitude_m == pytest.approx(15000 * 0.3048)
    assert cfg.airspeed_m_per_s == pytest.approx(320 * 1852 / 3600)
    assert cfg.bob_weight is BobWeightMode.MANOEUVRE and cfg.trim_follow_s == 20.0
    assert cfg.link_spec == LinkSpec("fg", "127.0.0.1", 5500, 5501)
    assert cfg.owns_trim and cfg.controls == ("elevator", "aileron")
    assert (cfg.plausibility.n_z_max_g, cfg.plausibility.n_z_rate_g_per_s,
            cfg.plausibility.n_z_min_g) == (8.0, 12.0, -5.0)
    pitch, roll = cfg.mapping(Axis.PITCH), cfg.mapping(Axis.ROLL)
    assert pitch is not None and roll is not None and cfg.mapping(Axis.YAW) is None
    assert (pitch.control, pitch.travel_m, pitch.sign) == ("elevator", 0.12, -1)
    assert pitch.schedule is not None and pitch.schedule.gradient_n_per_m[1] == 1751.26
    # defaults per axis: roll drives the aileron, right stick rolls right
    assert (roll.control, roll.sign) == ("aileron", 1)


def test_defaults_are_the_t38_pitch_axis_embedded() -> None:
    cfg = flight_config_from_dict({})
    assert cfg == FlightConfig()
    assert cfg.link_spec is None
    m = cfg.mapping(Axis.PITCH)
    assert m is not None and m.control == "elevator" and m.sign == -1


@pytest.mark.parametrize(("period_s", "rate_hz", "expected"), [
    (0.001, 120.0, 1), (1 / 32, 120.0, 4), (1 / 64, 120.0, 2), (1 / 32, 128.0, 4),
    (1 / 16, 120.0, 8), (0.001, 2500.0, 3),
], ids=["1kHz", "32Hz", "64Hz", "32Hz-exact", "16Hz", "1kHz-fast"])
def test_whole_substeps_reach_the_rate(period_s: float, rate_hz: float, expected: int) -> None:
    n = FlightConfig(substep_rate_hz=rate_hz).substeps(period_s)
    assert n == expected
    assert n / period_s >= rate_hz * (1 - 1e-9)


@given(st.floats(-0.5, 0.5), st.floats(0.01, 0.5), st.sampled_from([1, -1]))
def test_mapping_scales_signs_and_limits(x: float, travel: float, sign: int) -> None:
    m = AxisMapping(Axis.PITCH, "elevator", travel, sign)
    u = m.command_norm(x)
    assert -1.0 <= u <= 1.0
    if abs(x) <= travel:
        assert u == pytest.approx(sign * x / travel)
        assert m.position_m(u) == pytest.approx(x)
    else:
        assert abs(u) == 1.0 and math.copysign(1.0, u) == sign * math.copysign(1.0, x)


def test_non_finite_stick_commands_neutral() -> None:
    assert AxisMapping(Axis.PITCH, "elevator").command_norm(math.nan) == 0.0


@pytest.mark.parametrize(("text", "expected"), [
    ("embedded", None),
    ("fg:127.0.0.1:5500:5501", LinkSpec("fg", "127.0.0.1", 5500, 5501)),
    (" fg:10.0.0.2:1:65535 ", LinkSpec("fg", "10.0.0.2", 1, 65535)),
    ("fg:localhost:5500:5501", LinkSpec("fg", "localhost", 5500, 5501)),
    ("fg:sim-1.example.org:5500:5501", LinkSpec("fg", "sim-1.example.org", 5500, 5501)),
    ("fg:::1:5500:5501", LinkSpec("fg", "::1", 5500, 5501)),
    ("fg:[::1]:5500:5501", LinkSpec("fg", "::1", 5500, 5501)),
    ("fg:[fe80::1]:5500:5501", LinkSpec("fg", "fe80::1", 5500, 5501)),
    ("xplane:127.0.0.1:49000", LinkSpec("xplane", "127.0.0.1", 0, 49000)),
    ("xplane:[::1]:49000", LinkSpec("xplane", "::1", 0, 49000)),
    ("xplane:cockpit:49000", LinkSpec("xplane", "cockpit", 0, 49000)),
], ids=["embedded", "loopback", "bounds", "localhost", "fqdn", "ipv6-bare", "ipv6",
        "ipv6-link-local", "xplane", "xplane-ipv6", "xplane-name"])
def test_link_specs(text: str, expected: LinkSpec | None) -> None:
    assert parse_link_spec(text) == expected
    if expected is not None:
        assert parse_link_spec(str(expected)) == expected


@pytest.mark.parametrize(("text", "needle"), [
    ("fg:127.0.0.1:5500", "fg:HOST"), ("udp:127.0.0.1:1:2", "fg:HOST"),
    ("fg:bad_host:1:2", "host name"), ("fg:-x:1:2", "host name"),
    ("fg:127.0.0.1:x:2", "FDM_PORT"),
    ("fg:127.0.0.1:1:0", "CTRLS_PORT"), ("fg:127.0.0.1:70000:2", "FDM_PORT"),
    ("xplane:127.0.0.1", "xplane:HOST:PORT"), ("xplane:127.0.0.1:0", "PORT"),
    ("fg::1:2", "fg:HOST"),
], ids=["parts", "scheme", "underscore", "leading-dash", "port-text", "port-zero",
        "port-big", "xplane-parts", "xplane-port", "empty-host"])
def test_bad_link_specs_are_one_line_errors(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle) as info:
        parse_link_spec(text, key="--flight")
    assert str(info.value).startswith("--flight") and "\n" not in str(info.value)


@pytest.mark.parametrize(("data", "key"), [
    ({"airspeed_kts": -5}, "flight.airspeed_kts"),
    ({"altitude_ft": math.inf}, "flight.altitude_ft"),
    ({"aircraft": ""}, "flight.aircraft"),
    ({"aircraft": 38}, "flight.aircraft"),
    ({"bob_weight": "half"}, "flight.bob_weight"),
    ({"trim_follow_s": 0}, "flight.trim_follow_s"),
    ({"stale_after_frames": 0}, "flight.stale_after_frames"),
    ({"stale_after_frames": 2.5}, "flight.stale_after_frames"),
    ({"fade_s": 0}, "flight.fade_s"),
    ({"link": "fg:nowhere"}, "flight.link"),
    ({"owns_trim": "yes"}, "flight.owns_trim"),
    ({"owns_trim": True, "axes": {"roll": {}}}, "flight.owns_trim needs"),
    ({"rref_rate_hz": 0}, "flight.rref_rate_hz"),
    ({"plausibility": {"n_z_max_g": 0.5}}, "1 g must lie"),
    ({"plausibility": {"n_z_rate_g_per_s": -1}}, "flight.plausibility.n_z_rate_g_per_s"),
    ({"plausibility": {"reject_run": 0}}, "flight.plausibility.reject_run"),
    ({"plausibility": {"altitude_min_m": 10.0, "altitude_max_m": 5.0}}, "altitude_min_m"),
    ({"plausibility": {"max_g": 9}}, "flight.plausibility: unknown key 'max_g'"),
    ({"plausibility": 3}, "flight.plausibility must be a table"),
    ({"wings": 2}, "unknown key 'wings'"),
    ({"axes": {"pitch": {"control": "flaps"}}}, "flight.axes.pitch.control"),
    ({"axes": {"pitch": {"travel_m": 0}}}, "flight.axes.pitch.travel_m"),
    ({"axes": {"pitch": {"sign": 2}}}, "flight.axes.pitch.sign"),
    ({"axes": {"pitch": {"gain": 2}}}, "flight.axes.pitch: unknown key 'gain'"),
    ({"axes": {"twist": {}}}, "unknown axis"),
    ({"axes": {"pitch": {}, "roll": {"control": "elevator"}}}, "same control"),
    ({"axes": {"pitch": {"schedule": {"over": "dynamic_pressure_pa", "at": [1, 2]}}}},
     "flight.axes.pitch.schedule.gradient_n_per_m is required"),
    ({"axes": {"pitch": {"schedule": {"over": "q", "at": [1, 2],
                                      "gradient_n_per_m": [1, 2]}}}},
     "flight.axes.pitch.schedule.over"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_bad_values_name_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        flight_config_from_dict(data)
    assert key in str(info.value) and "\n" not in str(info.value)
