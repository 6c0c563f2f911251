"""The run report: the summary ``loader-rt run`` prints, built from a typed record.

:class:`RunRecord` is what a run leaves behind (how it ended, the loop with its
traces, counters and events, the loader-rate traces of the simulated world, the
step the pilot made, the compensated designs, the bus budget, the aircraft);
:func:`run_report` turns it into the summary: per axis the identified step
response (:mod:`loader_rt.runtime.summary`, :mod:`loader_rt.analysis.identify`)
beside the design, the counters, the events, the aircraft block.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from loader_rt.analysis.identify import sampled_loop_order
from loader_rt.config import Profile
from loader_rt.errors import AnalysisError
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.model import FlightModel
from loader_rt.messages import Axis, CommandMode
from loader_rt.rates import BusBudget
from loader_rt.runtime.axes import AxisRuntime
from loader_rt.runtime.events import LoopEventKind
from loader_rt.runtime.loop import FeelLoop
from loader_rt.runtime.summary import step_summary
from loader_rt.runtime.timing import FrameStats


@dataclass(frozen=True, slots=True)
class PilotStep:
    """The step the pilot made (the summary identifies its response)."""

    time_s: float
    amplitude_n: float
    asynchronous: bool


@dataclass(frozen=True, slots=True)
class LogRecord:
    path: str
    frames: int
    failed: str | None


@dataclass(frozen=True)
class RunRecord:
    """What one run leaves behind."""

    profile: Profile
    outcome: str
    stop_signal: str | None
    simulated_clock: bool
    pilot_input: str
    warnings: list[str]
    stats: FrameStats
    loop: FeelLoop
    budget: BusBudget
    t_origin_s: float = 0.0
    step: PilotStep | None = None
    log: LogRecord | None = None
    loader_traces: Mapping[Axis, Any] = field(default_factory=dict)
    """The simulated world's loader-rate traces per axis (a real loader: none)."""
    designs: Mapping[Axis, Any] = field(default_factory=dict)
    """Compensated mode: the centre design of every axis."""
    flight_config: FlightConfig | None = None
    flight: FlightModel | None = None


def run_report(rec: RunRecord) -> dict[str, Any]:
    """The run summary of ``rec`` (the JSON ``loader-rt run`` prints)."""
    loop, stats, t0 = rec.loop, rec.stats, rec.t_origin_s
    stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
    t_end = (stop.t_s if stop is not None else math.inf) - t0
    return {
        "outcome": rec.outcome,
        "log": None if rec.log is None else {
            "path": rec.log.path, "frames": rec.log.frames, "failed": rec.log.failed},
        "stop_signal": rec.stop_signal,
        "mode": loop.feel_mode,
        "profile": rec.profile.name,
        "period": rec.profile.period_s,
        "clock": "simulated" if rec.simulated_clock else "real",
        "frames": stats.frames,
        "overruns": stats.overruns,
        "missed": stats.missed,
        "wake_latency_us": dict(stats.wake_latency.summary_us().items()),
        "compute_us": stats.compute.summary_us(),
        "rx_errors": dict(loop.rx_errors),
        "rx_info": dict(loop.rx_info),
        "input": rec.pilot_input,
        "warnings": rec.warnings,
        "events": [
            {"t_s": round(e.t_s - t0, 6), "event": e.text, "kind": e.kind.name.lower(),
             "axis": e.axis.label if e.axis is not None else None}
            for e in loop.events
        ],
        "events_dropped": loop.events.dropped,
        "supervision": {
            a.axis.label: {"foreign": a.foreign, "stale": a.stale, "superseded": a.superseded,
                           "recovery_attempts": a.sup.attempts}
            for a in loop.axes.values()
        },
        "axes": {a.axis.label: _axis_entry(rec, a, t_end) for a in rec.profile.axes},
        "bus_load": rec.budget.as_dict(),
        **({"aircraft": _aircraft(rec)} if rec.flight is not None else {}),
    }


def _axis_entry(rec: RunRecord, axis_cfg: Any, t_end: float) -> dict[str, Any]:
    """One axis: its phase, omega_c and, after a step, the identified response."""
    loop, t0 = rec.loop, rec.t_origin_s
    rt_ = loop.axes[axis_cfg.axis]
    entry: dict[str, Any] = {"phase": rt_.phase.value,
                             "omega_c": round(axis_cfg.omega_c_rad_per_s, 4)}
    step = rec.step
    if step is None or not step.amplitude_n:
        return entry
    trace = rec.loader_traces.get(axis_cfg.axis)
    entry.update(step_summary(
        frame_time_s=[t - t0 for t in rt_.trace.time_s],
        frame_position_m=rt_.trace.position_m,
        loader_time_s=trace.time_s if trace else None,
        loader_position_m=trace.position_m if trace else None,
        t_step_s=step.time_s,
        t_end_s=t_end,
        amplitude_n=step.amplitude_n,
        static_gradient_n_per_m=(axis_cfg.gradient_n_per_m
                                 + axis_cfg.bob_weight_n_per_rad * axis_cfg.gearing_rad_per_m),
        mass_kg=axis_cfg.mass_kg,
        legacy_order=(sampled_loop_order(axis_cfg.actuator_lag_s)
                      if loop.mode is CommandMode.LEGACY else None),
    ))
    design = rec.designs.get(axis_cfg.axis) if loop.compensated else None
    if design is not None:
        entry.update(_compensated_figures(rt_, design, step, t0, t_end))
    entry["case"] = "async" if step.asynchronous else "sync"
    return entry


def _compensated_figures(rt_: AxisRuntime, design: Any, step: PilotStep, t_origin: float,
                         t_end: float) -> dict[str, Any]:
    """The compensated loop's pair beside the design's: the plant (mass, damping) the
    frame-rate step response shows, fitted through the design's own recursion, and the
    pair of the law on that plant (:func:`loader_rt.analysis.compensated.fit_plant`).
    Where that fit fails (a response the loop does not explain), the pair of a free ARX
    fit of the loop's characteristic order instead (``pair_fit: "arx"``)."""
    from loader_rt.analysis.compensated import (  # only compensated runs need it
        closed_loop_poles,
        fit_pair,
        fit_plant,
        target_s,
    )

    t = np.asarray(rt_.trace.time_s) - t_origin
    x = np.asarray(rt_.trace.position_m)
    sel = (t >= step.time_s - 1e-9) & (t <= t_end)
    s_target = target_s(design)
    out: dict[str, Any] = {
        "design_omega_n": round(abs(s_target), 4),
        "design_zeta": round(-s_target.real / abs(s_target), 4),
        "design_poles_abs_z": sorted((round(float(abs(z)), 4)
                                      for z in closed_loop_poles(design)), reverse=True),
    }
    y = x[sel][:PAIR_FIT_FRAMES] * design.k_effective_n_per_m / step.amplitude_n
    try:
        fitted = fit_plant(y, design, asynchronous=step.asynchronous)
        mode, how = fitted.mode, "plant"
        out.update(design_mass_kg=design.mass_kg,
                   design_damping_n_s_per_m=design.hardware_damping_n_s_per_m,
                   fitted_mass_kg=round(fitted.mass_kg, 5),
                   fitted_damping_n_s_per_m=round(fitted.damping_n_s_per_m, 4),
                   pair_fit_rms=round(fitted.rms, 6))
    except AnalysisError:
        try:
            mode, how = fit_pair(x[sel], design), "arx"
        except AnalysisError:
            return out
    if math.isfinite(mode.omega_n_rad_per_s):
        omega_c = design.omega_c_rad_per_s
        out.update(omega_n=round(mode.omega_n_rad_per_s, 4), zeta=round(mode.zeta, 4),
                   frequency_ratio=round(mode.omega_n_rad_per_s / omega_c, 4),
                   response="oscillatory", pair_fit=how)
    return out


PAIR_FIT_FRAMES = 64
"""Frames of the step response the compensated pair is fitted to (2 s at 32 Hz: the
pair is spent in about ten; more adds only the sensor's quantisation)."""


def _aircraft(rec: RunRecord) -> dict[str, Any]:
    """The ``aircraft`` block: model, condition, trim, n_z peak/steady, stick force
    per g (``loader_rt.flight.summary``), the flight model's frame cost and counters."""
    from loader_rt.flight.summary import aircraft_block

    cfg, model, loop, t_origin = rec.flight_config, rec.flight, rec.loop, rec.t_origin_s
    assert cfg is not None and model is not None
    trim = model.trim_state  # a link: measured from the simulator's settled data
    nz = loop.flight_trace.position_m  # (time, n_z, q) rows: n_z is the second
    pitch = loop.axes.get(Axis.PITCH)
    after = rec.step.time_s if rec.step is not None else 0.0
    t = loop.flight_trace.time_s
    nz_after = [n for tt, n in zip(t, nz, strict=True) if tt - t_origin >= after]
    force: list[float] = []
    if pitch is not None:
        force = [f for tt, f in zip(pitch.trace.time_s, pitch.trace.command_n, strict=True)
                 if tt - t_origin >= after]
    stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
    if stop is not None:  # the steady part ends where the fade-out starts
        n_keep = sum(1 for tt in t if after <= tt - t_origin < stop.t_s - t_origin)
        nz_after, force = nz_after[:n_keep], force[:n_keep]
    block = aircraft_block(
        aircraft=cfg.aircraft, altitude_ft=cfg.altitude_ft, airspeed_kts=cfg.airspeed_kts,
        trim_n_z_g=trim.n_z_g if trim is not None else None,
        pitch_trim_norm=(trim.pitch_trim_norm if trim is not None
                         and math.isfinite(trim.pitch_trim_norm) else None),
        n_z_g=nz_after,
        stick_force_n=force, frame_cost_us=loop.flight.cost.summary_us() if loop.flight else None, link=cfg.link)
    block["counters"] = model.counters()
    rate = getattr(model, "packet_rate_hz", None)
    if rate is not None:
        block["packet_rate_hz"] = round(float(rate), 2)
    q = loop.flight_trace.command_n
    if q:
        block["dynamic_pressure_pa"] = {"min": round(min(q), 1), "max": round(max(q), 1)}
    return block


__all__ = ["LogRecord", "PilotStep", "RunRecord", "run_report"]
