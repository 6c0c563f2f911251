"""The t38-pitch profile: its feel part and its [flight] table load through
loader_rt.config and parse with flight_config_from_dict, and the stability guard accepts legacy mode
over the whole q-feel range of its schedule."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources

from loader_rt.config import load_profile
from loader_rt.feel.schedule import evaluate, gradient_range, schedule_points
from loader_rt.flight.config import flight_config_from_dict
from loader_rt.flight.jsbsim_model import JSBSimModel
from loader_rt.messages import Axis
from loader_rt.runtime.guard import predict


def _flight_block() -> dict:
    table = dict(load_profile("t38-pitch").flight)
    text = resources.files("loader_rt.profiles").joinpath("t38-pitch.toml").read_text("utf-8")
    assert table == tomllib.loads(text)["flight"]  # the profile keeps the table as read
    return table


def test_feel_part_loads_and_flight_part_parses() -> None:
    profile = load_profile("t38-pitch")
    cfg = flight_config_from_dict(_flight_block())
    mapping = cfg.mapping(Axis.PITCH)
    assert mapping is not None and mapping.schedule is not None
    assert mapping.travel_m == profile.axis(Axis.PITCH).travel_m
    # the schedule passes through the profile's static gradient at the trimmed condition
    model = JSBSimModel(cfg, profile.period_s)
    k = evaluate(mapping.schedule, model.trim_state.dynamic_pressure_pa).gradient_n_per_m
    assert abs(k - profile.axis(Axis.PITCH).gradient_n_per_m) < 2.0


def test_legacy_mode_is_stable_over_the_whole_schedule() -> None:
    profile = load_profile("t38-pitch")
    axis = profile.axis(Axis.PITCH)
    mapping = flight_config_from_dict(_flight_block()).mapping(Axis.PITCH)
    assert mapping is not None and mapping.schedule is not None
    lo, hi = gradient_range(mapping.schedule)
    for point in schedule_points(mapping.schedule):
        p = predict(dataclasses.replace(axis, gradient_n_per_m=point.gradient_n_per_m),
                    profile.period_s)
        assert p.stable and p.zeta is not None and p.zeta > 0.5
    assert (lo, hi) == (900.0, 2400.0)
