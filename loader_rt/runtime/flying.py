"""The flight stage: the flight model stepped once a frame, its state turned into
each axis's flight condition (q-feel gradient, bob weight from ``n_z``).

Stepped right after the read with every axis's sampled ``x[n]``, ``x'[n]``; the
conditions go into the commands computed this frame, published at ``t_{n+1}``
(see ``loader_rt.flight.model``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping

from loader_rt.feel.computer import FeelParams, FlightCondition
from loader_rt.flight.bobweight import BobState, initial_bob_state
from loader_rt.flight.config import BobWeightMode, FlightConfig
from loader_rt.flight.feel_input import StaticFeel, flight_feel
from loader_rt.flight.model import ControlInput, Controls, FlightModel, FlightState
from loader_rt.messages import Axis, LoaderState
from loader_rt.runtime.events import LoopEvent
from loader_rt.runtime.timing import LatencyHistogram
from loader_rt.runtime.trace import Trace

_TOTAL = BobWeightMode.TOTAL


class FlightStage:
    """One flight model feeding the feel of ``params``' axes."""

    def __init__(self, flight: FlightModel, config: FlightConfig | None,
                 params: Mapping[Axis, FeelParams], period_s: float, *,
                 trace_capacity: int) -> None:
        self.flight, self.config, self.period_s = flight, config, period_s
        self.params = dict(params)
        self.state: FlightState = flight.state
        self.trace = Trace(trace_capacity)
        """Per frame: time, n_z [g], dynamic pressure [Pa] (for the summary and plots)."""
        self.cost = LatencyHistogram()
        """Wall time of the flight model's step per frame."""
        self._bob: dict[Axis, BobState] = {ax: initial_bob_state(flight.state.n_z_g)
                                           for ax in params}

    def step(self, now: float, states: Iterable[tuple[Axis, LoaderState | None]]
             ) -> tuple[dict[Axis, FlightCondition], list[LoopEvent]]:
        """Step the model with this frame's sampled stick; the conditions per axis and
        the link's events (lost, faded, back, implausible ...)."""
        controls = {ax: ControlInput(st.position_m, st.velocity_m_per_s)
                    for ax, st in states if st is not None}
        t0 = time.perf_counter()
        fs = self.flight.step(Controls(now, controls))
        self.cost.record_s(time.perf_counter() - t0)
        self.state = fs
        self.trace.add(now, fs.n_z_g, fs.dynamic_pressure_pa)
        events = [LoopEvent(ev.t_s, ev.kind, None, ev.detail) for ev in self.flight.take_events()]
        cfg = self.config
        conditions = {}
        for ax, p in self.params.items():
            mapping = cfg.mapping(ax) if cfg is not None else None
            static = StaticFeel(p.gradient_n_per_m, 0.0, p.software_damping_n_s_per_m,
                                p.bob_weight_n_per_g)
            self._bob[ax], feel = flight_feel(
                static, mapping.schedule if mapping is not None else None, fs, self._bob[ax],
                mode=cfg.bob_weight if cfg is not None else _TOTAL, period_s=self.period_s,
                trim_follow_s=cfg.trim_follow_s if cfg is not None else math.inf)
            conditions[ax] = FlightCondition(feel.gradient_n_per_m, feel.bob_fast_n,
                                             feel.bob_trim_n, fs.n_z_g)
        return conditions, events


__all__ = ["FlightStage"]
