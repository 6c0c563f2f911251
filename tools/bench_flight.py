"""Frame cost of the flight model in the feel loop against the loop without it.

    python tools/bench_flight.py [--frames 20000] [--aircraft T38]

Two cases (issue 11): 3 axes at 1 kHz (profile ``three-axis-1khz``) and 1 axis
at 32 Hz (profile ``f5e-pitch``). Every frame, interleaved so both see the
same machine load:

- ``loop``: the whole feel-loop frame as the daemon runs it today
  (``FeelLoop.frame``: decode the loader states from a virtual CAN bus, feel
  computer, encode, send): the baseline;
- ``flight``: what the flight model adds per frame: JSBSim (``substeps``
  whole sub-steps of the frame), the q-feel schedule and the bob weight for
  each axis.

Prints microseconds (p50, p99, max) of each, the ratio
``(loop + flight) / loop`` at p50 and the flight model's p99 as a share of the
frame budget. All figures come from the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

from loader_rt.bus import make_frame, open_bus
from loader_rt.codec import Codec
from loader_rt.config import BusConfig, load_profile
from loader_rt.feel.schedule import evaluate, make_schedule
from loader_rt.flight.bobweight import bob_weight, initial_bob_state
from loader_rt.flight.config import AxisMapping, BobWeightMode, FlightConfig
from loader_rt.flight.jsbsim_model import JSBSimModel
from loader_rt.flight.model import ControlInput, Controls
from loader_rt.messages import Axis, LoaderState
from loader_rt.runtime.clock import SimulatedClock
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.scheduler import FrameTick

CONTROL = {Axis.PITCH: ("elevator", -1), Axis.ROLL: ("aileron", 1), Axis.YAW: ("rudder", 1)}
SCHEDULE = make_schedule("dynamic_pressure_pa", (5_000.0, 15_000.0, 30_000.0),
                         (900.0, 1_751.26, 2_600.0))


def _us(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1e6
    return {"p50": round(float(np.percentile(a, 50)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


def bench(profile_name: str, frames: int, aircraft: str) -> dict[str, Any]:
    profile = load_profile(profile_name)
    axes = tuple(a.axis for a in profile.axes)
    T = profile.period_s
    cfg = FlightConfig(aircraft=aircraft, axes=tuple(
        AxisMapping(ax, CONTROL[ax][0], next(a.travel_m for a in profile.axes if a.axis is ax),
                    CONTROL[ax][1]) for ax in axes))
    model = JSBSimModel(cfg, T)
    bob = {ax: initial_bob_state(model.trim_state.n_z_g) for ax in axes}
    kb = {a.axis: a.bob_weight_n_per_g for a in profile.axes}
    channel = f"loader-rt-bench-flight-{os.getpid()}"
    bus_cfg = BusConfig(interface="virtual", channel=channel)
    fc_bus, loader_bus = open_bus(bus_cfg), open_bus(bus_cfg)
    try:
        codec, clock = Codec(), SimulatedClock()
        loop = FeelLoop(profile, fc_bus, clock=clock)
        loop_s, flight_s = [], []
        for k in range(frames):
            x = 0.01 * np.sin(2 * np.pi * 0.5 * k * T)  # a gentle 0.5 Hz stick motion
            for ax in axes:
                arb, data = codec.encode(LoaderState(ax, x, 0.0, 5.0, True, profile.mode,
                                                     False, False))
                loader_bus.send(make_frame(arb, data))
            clock.set(k * T)
            tick = FrameTick(k, clock.now(), clock.now(), 0)
            t0 = time.perf_counter()
            loop.frame(tick)
            t1 = time.perf_counter()
            state = model.step(Controls(k * T, {ax: ControlInput(x) for ax in axes}))
            for ax in axes:
                evaluate(SCHEDULE, state.dynamic_pressure_pa)
                bob[ax], _ = bob_weight(BobWeightMode.MANOEUVRE, kb[ax], state.n_z_g, bob[ax],
                                        period_s=T)
            t2 = time.perf_counter()
            loop_s.append(t1 - t0)
            flight_s.append(t2 - t1)
            while loader_bus.recv(timeout=0.0) is not None:
                pass
        lp, fp = _us(loop_s), _us(flight_s)
        return {
            "profile": profile_name, "axes": len(axes), "rate_hz": round(1 / T, 3),
            "aircraft": aircraft, "substeps": model.substeps, "frames": frames,
            "loop_us": lp, "flight_us": fp,
            "ratio_with_flight_p50": round((lp["p50"] + fp["p50"]) / lp["p50"], 2),
            "flight_p99_percent_of_frame": round(fp["p99"] / (T * 1e6) * 100, 3),
        }
    finally:
        fc_bus.shutdown()
        loader_bus.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--aircraft", default="T38")
    args = parser.parse_args()
    for name in ("three-axis-1khz", "f5e-pitch"):
        print(json.dumps(bench(name, args.frames, args.aircraft)))


if __name__ == "__main__":
    main()
