"""The embedded flight model: JSBSim in-process.

``JSBSimModel(config, period_s)`` loads any aircraft of the JSBSim data that
the ``jsbsim`` wheel ships (``T38``, the trainer sibling of the paper's F-5E,
``f16``, ``c172x``, ...), sets the initial condition (altitude, calibrated
airspeed, level flight, engines running, gear up), trims it with JSBSim's own
full trim and then integrates ``n`` whole sub-steps of ``T / n`` per frame,
``n = ceil(T * substep_rate_hz)`` (1 kHz frames: 1 sub-step of 1 ms; 32 Hz
frames: 4 of 1/128 s). Same inputs, same numbers: no wall clock inside.

Trim moves the **surface command**, not the spring centre: JSBSim's trim
sets ``fcs/pitch-trim-cmd-norm``, which the aircraft's flight control system
adds to the stick's elevator command. The stick therefore rests hands-off at
its centre (``x = 0``, zero spring force) in trimmed flight, the spring centre
``x0`` stays 0, and the trim position is reported in every state
(``pitch_trim_norm``). (Moving ``x0`` instead would make the loader hold the
stick off-centre at the trimmed condition: parallel trim, not modelled here.)

JSBSim's console output is silenced: a quiet logger is installed for the
thread (JSBSim keeps one logger per thread), and the last error lines it
swallowed are quoted in our one-line errors.

No asyncio, no sockets: this module runs on the frame path synchronously.
"""

from __future__ import annotations

import collections
import dataclasses
import difflib
import math
import os
from typing import Any

import jsbsim

from loader_rt.errors import ConfigError
from loader_rt.flight.config import FlightConfig
from loader_rt.flight.model import Controls, FlightState

PSF_PA = 47.88025898033584
KT_M_PER_S = 1852.0 / 3600.0
FT_M = 0.3048

_PROPS = {
    "elevator": "fcs/elevator-cmd-norm",
    "aileron": "fcs/aileron-cmd-norm",
    "rudder": "fcs/rudder-cmd-norm",
}
_WELL_KNOWN = ("T38", "f16", "c172x", "F4N", "A4", "737")


class _QuietLogger(jsbsim.FGLogger):
    """Swallows JSBSim's console output, keeping the last error lines."""

    def __init__(self) -> None:
        super().__init__()
        self.errors: collections.deque[str] = collections.deque(maxlen=8)
        self._parts: list[str] = []
        self._level: Any = None

    def set_level(self, level: Any) -> None:
        self._level = level
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        pass

    def message(self, message: str) -> None:
        if len(self._parts) < 64:
            self._parts.append(message)

    def format(self, fmt: Any) -> None:
        pass

    def flush(self) -> None:
        if self._parts and self._level is not None and self._level >= jsbsim.LogLevel.ERROR:
            text = " ".join("".join(self._parts).split())
            if text:
                self.errors.append(text)
        self._parts = []


_LOGGER: _QuietLogger | None = None


def _quiet() -> _QuietLogger:
    """Install (once per process, for the calling thread) and return the quiet logger."""
    global _LOGGER
    if _LOGGER is None:
        _LOGGER = _QuietLogger()
    if jsbsim.get_logger() is not _LOGGER:
        jsbsim.set_logger(_LOGGER)
    return _LOGGER


def aircraft_names(root_dir: str | None = None) -> list[str]:
    """Names of the aircraft in the JSBSim data (``<root>/aircraft/<name>/<name>.xml``)."""
    root = os.path.join(root_dir or jsbsim.get_default_root_dir(), "aircraft")
    try:
        entries = os.listdir(root)
    except OSError:
        return []
    return sorted(
        (n for n in entries if os.path.isfile(os.path.join(root, n, f"{n}.xml"))), key=str.lower
    )


def _unknown_aircraft(name: str, root_dir: str | None) -> ConfigError:
    names = aircraft_names(root_dir)
    few = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    few += [n for n in _WELL_KNOWN if n in names and n not in few]
    return ConfigError(
        f"unknown aircraft {name!r} (JSBSim aircraft include {', '.join(few[:6])}; "
        f"{len(names)} in all)"
    )


class JSBSimModel:
    """JSBSim in-process, trimmed at the configured condition (see module doc).

    Raises ``ConfigError`` for an unknown aircraft or a condition it cannot trim.
    """

    def __init__(self, config: FlightConfig, period_s: float, *, root_dir: str | None = None):
        if not (math.isfinite(period_s) and period_s > 0):
            raise ConfigError(f"period_s must be positive, got {period_s!r}")
        self.config = config
        self._period_s = period_s
        self.substeps = config.substeps(period_s)
        self.dt_s = period_s / self.substeps
        log = _quiet()
        self._fdm = jsbsim.FGFDMExec(root_dir)
        self._fdm.set_debug_level(0)
        name = config.aircraft
        if "/" in name or "\\" in name or name not in aircraft_names(root_dir):
            raise _unknown_aircraft(name, root_dir)
        try:
            loaded = self._fdm.load_model(name)
        except jsbsim.BaseError as err:
            raise ConfigError(f"aircraft {name!r} failed to load: {err}") from err
        if not loaded:
            detail = log.errors[-1] if log.errors else "JSBSim refused it"
            raise ConfigError(f"aircraft {name!r} failed to load: {detail}")
        # some aircraft files carry their own <output> directives (c172x writes
        # JSBout172B.csv into the working directory, even disabled): send them all to
        # the null device, so the embedded model writes no files
        n = 0
        while n < 64 and self._fdm.set_output_filename(n, os.devnull):
            n += 1
        self._fdm.disable_output()
        self._pm = self._fdm.get_property_manager()
        condition = (f"level flight at {config.altitude_ft:g} ft, "
                     f"{config.airspeed_kts:g} kt CAS")
        fdm = self._fdm
        fdm["ic/h-sl-ft"] = config.altitude_ft
        fdm["ic/vc-kts"] = config.airspeed_kts
        fdm["ic/gamma-deg"] = 0.0
        fdm.set_dt(self.dt_s)
        try:
            fdm.run_ic()
            fdm["propulsion/set-running"] = -1
            if self._pm.hasNode("gear/gear-cmd-norm"):
                fdm["gear/gear-cmd-norm"] = 0.0
            fdm.do_trim(1)  # full trim (tFull)
        except jsbsim.TrimFailureError:
            raise ConfigError(f"aircraft {name!r} cannot trim in {condition}") from None
        except jsbsim.BaseError as err:
            raise ConfigError(f"aircraft {name!r} cannot start in {condition}: {err}") from None
        self._in = {m.axis: (m, self._node(_PROPS[m.control])) for m in config.axes}
        self._n_z = self._node("accelerations/n-pilot-z-norm")
        self._qbar = self._node("aero/qbar-psf")
        self._vc = self._node("velocities/vc-kts")
        self._trim = self._node("fcs/pitch-trim-cmd-norm")
        self._alt = self._node("position/h-sl-ft")
        self._elev = self._pm.get_node("fcs/elevator-pos-norm")
        self._wow = self._pm.get_node("gear/wow")
        self._counts = collections.Counter({"steps": 0, "nonfinite": 0})
        self._trim_n_z_g = math.nan
        state = self._read()
        if not state.is_finite():
            raise ConfigError(f"aircraft {name!r} gives a non-finite state in {condition}")
        self._trim_n_z_g = state.n_z_g
        self._state = self._trim_state = dataclasses.replace(state, trim_n_z_g=state.n_z_g)

    def _node(self, path: str) -> jsbsim.FGPropertyNode:
        node = self._pm.get_node(path)
        if node is None:
            raise ConfigError(f"aircraft {self.config.aircraft!r} has no JSBSim property {path!r}")
        return node

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def trim_state(self) -> FlightState:
        """The trimmed initial state (its ``n_z`` is the bob-weight reference)."""
        return self._trim_state

    @property
    def state(self) -> FlightState:
        return self._state

    def _read(self) -> FlightState:
        return FlightState(
            time_s=self._fdm.get_sim_time(),
            # JSBSim's pilot-station acceleration is body z, positive down:
            # the load factor the pilot (and a bob weight) feels is its negative
            n_z_g=-self._n_z.get_double_value(),
            dynamic_pressure_pa=self._qbar.get_double_value() * PSF_PA,
            calibrated_airspeed_m_per_s=self._vc.get_double_value() * KT_M_PER_S,
            pitch_trim_norm=self._trim.get_double_value(),
            on_ground=bool(self._wow.get_double_value()) if self._wow is not None else False,
            elevator_norm=self._elev.get_double_value() if self._elev is not None else 0.0,
            altitude_m=self._alt.get_double_value() * FT_M,
            trim_n_z_g=self._trim_n_z_g,
        )

    def step(self, controls: Controls) -> FlightState:
        """Hold the surface commands made from ``controls`` for one frame, integrate
        ``substeps`` sub-steps and return the state at the end of the frame."""
        for axis, (mapping, node) in self._in.items():
            ci = controls.axes.get(axis)
            node.set_double_value(mapping.command_norm(ci.position_m) if ci is not None else 0.0)
        run = self._fdm.run
        for _ in range(self.substeps):
            run()
        self._counts["steps"] += 1
        state = self._read()
        if state.is_finite():
            self._state = state
        else:
            self._counts["nonfinite"] += 1
        return self._state

    def counters(self) -> dict[str, int]:
        return dict(self._counts)

    def take_events(self) -> list[Any]:
        """None: an embedded model has no link."""
        return []

    def close(self) -> None:
        """Nothing to release beyond the JSBSim instance (freed with the object)."""
