"""Frozen, validated configuration, loaded once from TOML.

A profile describes the feel of each axis, the loader hardware and the bus.
Built-in profiles live in ``loader_rt/profiles/*.toml`` (package data);
``load_profile(name)`` reads one, ``load_config(path)`` reads a user file.
Every value is checked here, before anything engages: a bad value raises
:class:`~loader_rt.errors.ConfigError` naming the key.

Units are SI and the unit is in each key's name.

Types are strict: a number is a TOML integer or float (never a bool or a
string), an integer key needs a TOML integer, a flag needs a TOML bool.
Every number has a physical range, kept as data in :data:`RANGES` (one table
for TOML files and command-line overrides, which go through
:meth:`Profile.replace` and :func:`validate` too):

==================================  ==================  ===================================
key                                  range               why the limit
==================================  ==================  ===================================
period_s                             (0, 1] s            a feel computer, not a batch job
fade_out_s                           [0, 10] s           a stop must end (SIGTERM, systemd)
state_timeout_s                      (0, 1] s            longer is no supervision at all
loader.sample_period_s               (0, 1] s, <= T      the loader reports at least per frame
loader.inner_rate_hz                 (0, 2e5] Hz         and <= 1000 inner steps per sample,
                                                         x axes <= 200,000 steps/s (measured,
                                                         MAX_INNER_STEPS_PER_S): the plant
                                                         keeps real time
loader.transport_delay_s             [0, 1] s
loader.watchdog_timeout_s            (0, 1] s            the loader's own safety net,
                                                         >= 2 x the gradient refresh period
                                                         when that is longer than T
loader.state_period_s                [0, 0.5] s           LoaderState period; 0 = one per frame
                                                         (T); a whole number of loader
                                                         samples, T / S or S / T whole,
                                                         (at most T outside gradient mode),
                                                         if > T: <= state_timeout_s / 2
gradient_refresh_s                   (0, 0.5] s           GradientCmd sent on change and at
                                                         least this often (the watchdog feed)
gradient_min_period_s                [0, 0.5] s           on-change GradientCmd at most this
                                                         often (0 = every frame), <= refresh
bus.load_limit                       (0, 1]              worst-case bus load refused above
loader.e2e_failure_limit             1 .. 14 (int)       bad commands in a row latch the loader
                                                         (within the 4-bit alive counter's
                                                         window)
loader.fade_in_s                     [0, 10] s
loader.safe_gradient_n_per_m         (0, 25000] N/m      a real spring (the DBC's ceiling)
loader.safe_damping_n_s_per_m        (0, 2500] N s/m     ... and real damping
loader.max_gradient_n_per_m          (0, 25000] N/m      loader plausibility: K above is rejected
loader.max_damping_n_s_per_m         (0, 2500] N s/m     ... and b above (DBC ranges)
loader.command_step_limit_n          (0, 400] N          a command's force step at the stick
loader.implausible_limit             1 .. 10 (int)       implausible commands that latch
loader.max_force_rate_n_per_s        (0, 2000] N/s       force rate of every transition
loader.centring_speed_m_per_s        (0, 0.5] m/s        spring-centre travel in a transition
loader.latch_fade_s                  [0, 10] s           latch-to-safe transition (at least)
loader.disengage_fade_s              [0, 10] s           an accepted DISENGAGE ramps down
loader.disengage_force_limit_n       (0, 50] N           DISENGAGE refused above this force
supervision.engage_timeout_s         (0, 10] s           the loader must confirm ENGAGE
supervision.engage_retry_s           (0, 10] s
supervision.mode_confirm_s           [0, 10] s
supervision.recover_hold_s           [0, 3600] s         healthy time before a recovery
supervision.rearm_attempts           0 .. 100 (int)      automatic attempts, then operator
supervision.rearm_backoff            [1, 10]
supervision.rearm_latched            true/false          attempts may re-arm a loader's own latch
supervision.attempts_reset_s         (0, 86400] s
supervision.max_rx_frames_per_frame  8 .. 4096 (int)     flood control
supervision.state_e2e_failure_limit  1 .. 14 (int)       bad LoaderState frames in a row
                                                         (default: loader.e2e_failure_limit)
supervision.sequence_break_limit     1 .. 14 (int)       state sequence breaks within 1 s
                                                         (default: loader.e2e_failure_limit)
supervision.send_failure_limit       1 .. 14 (int)       frames in a row with a failed send
                                                         (default: loader.e2e_failure_limit)
bus.bitrate                          1 .. 1e7 bit/s (int)
bus.data_bitrate                     0 .. 1.6e7 bit/s (int)  FD data phase (needs bus.fd)
axes.*.mass_kg                       (0, 1000] kg
axes.*.hardware_damping_n_s_per_m    [0, 1e5] N s/m
axes.*.gradient_n_per_m              [0, 1e7] N/m
axes.*.software_damping_n_s_per_m    [0, 1e5] N s/m
axes.*.bob_weight_n_per_g            [0, 1e4] N/g
axes.*.nz_c1_g                       [-10, 10] g
axes.*.nz_c2_g_per_rad               [0, 100] g/rad
axes.*.gearing_rad_per_m             [0, 1000] rad/m
axes.*.actuator_lag_s                [0, 10] s
axes.*.zeta                          (0, 2)
axes.*.force_limit_n                 (0, 1e5] N
axes.*.slew_limit_n_per_s            (0, inf] N/s        inf = no slew limit
axes.*.travel_m                      (0, 2] m
axes.*.stop_gradient_n_per_m         [0, 1e8] N/m
axes.*.friction_n, breakout_n        [0, 1e4] N          breakout 0 or >= friction
axes.*.dead_band_m                   [0, 1] m, < travel
axes.*.gradient_table                >= 2 finite points, increasing position
==================================  ==================  ===================================

A config file is read only if it is a regular file of at most
:data:`MAX_CONFIG_BYTES` (``--config /dev/zero`` is refused at once), and
tables and arrays nest at most :data:`MAX_TOML_DEPTH` deep (one line, no
``RecursionError``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import stat
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from loader_rt.errors import ConfigError
from loader_rt.messages import Axis, CommandMode


@dataclass(frozen=True)
class AxisConfig:
    """Feel and loader-hardware parameters of one axis (brief sections 1, 3, 7)."""

    axis: Axis
    mass_kg: float
    """Stick mass ``m``."""
    hardware_damping_n_s_per_m: float
    """Loader's own (analog) damping ``b``."""
    gradient_n_per_m: float
    """Spring gradient ``K``."""
    gradient_table: tuple[tuple[float, float], ...] = ()
    """Optional nonlinear spring: ``(position_m, force_n)`` points, increasing in
    position. When given, it replaces ``K x`` in the feel computer."""
    software_damping_n_s_per_m: float = 0.0
    """Digitally computed damping ``b1``."""
    bob_weight_n_per_g: float = 0.0
    """Bob weight ``K_b`` (force per g of normal acceleration)."""
    nz_c1_g: float = 1.0
    """``C1`` in ``n_z ~ C1 + C2 delta_e``."""
    nz_c2_g_per_rad: float = 1.1
    """``C2`` in ``n_z ~ C1 + C2 delta_e`` (the paper's 1.1 g/rad)."""
    gearing_rad_per_m: float = 3.2808
    """Elevator gearing ``K2``."""
    actuator_lag_s: float = 0.0
    """Elevator actuator lag ``tau``; 0 means no lag."""
    zeta: float = 0.7
    """Target damping ratio for gradient-mode damping."""
    force_limit_n: float = 500.0
    slew_limit_n_per_s: float = math.inf
    travel_m: float = 0.15
    """Electrical stops at +/- travel."""
    stop_gradient_n_per_m: float = 100_000.0
    friction_n: float = 0.0
    """Coulomb friction once moving."""
    breakout_n: float = 0.0
    """Static friction to overcome before the stick moves."""
    dead_band_m: float = 0.0

    @property
    def bob_weight_n_per_rad(self) -> float:
        """``K1 = K_b C2``: the dynamic bob-weight gain on ``delta_e``."""
        return self.bob_weight_n_per_g * self.nz_c2_g_per_rad

    @property
    def omega_c_rad_per_s(self) -> float:
        """Continuous natural frequency ``sqrt((K + K1 K2) / m)`` (brief section 3)."""
        k_total = self.gradient_n_per_m + self.bob_weight_n_per_rad * self.gearing_rad_per_m
        return math.sqrt(k_total / self.mass_kg)


@dataclass(frozen=True)
class LoaderConfig:
    """The loader (real or virtual) as the feel computer expects it."""

    sample_period_s: float = 0.001
    """Period of the loader's state frames."""
    inner_rate_hz: float = 10_000.0
    """Rate of the loader's inner servo loop (gradient mode, friction, stops)."""
    ideal_continuous: bool = False
    """Gradient mode evaluated exactly (closed form) instead of at ``inner_rate_hz``."""
    transport_delay_s: float = 0.0
    watchdog_timeout_s: float = 0.1
    e2e_failure_limit: int = 5
    """Consecutive commands of an axis failing E2E that latch the loader's fault (its
    P01 receivers tolerate a counter jump of this many frames). In TOML, also the
    default of the feel computer's limits (:data:`FEEL_LIMITS`)."""
    fade_in_s: float = 0.2
    safe_gradient_n_per_m: float = 300.0
    safe_damping_n_s_per_m: float = 150.0
    max_gradient_n_per_m: float = 20_000.0
    """Plausibility (loader side): a gradient command above this is rejected."""
    max_damping_n_s_per_m: float = 2_000.0
    """Plausibility: a damping command above this is rejected."""
    command_step_limit_n: float = 200.0
    """Plausibility: a command whose force at the present stick state differs from the
    force being rendered by more than this is rejected (no stick slams on one frame)."""
    implausible_limit: int = 3
    """Consecutive implausible commands that latch the loader's fault."""
    state_period_s: float = 0.0
    """Period of the loader's ``LoaderState`` frames; 0 = one per feel-computer frame
    (``T``). The loader still integrates at ``sample_period_s`` and reports every
    ``state_period_s / sample_period_s``-th sample (see :func:`state_period_s`)."""
    max_force_rate_n_per_s: float = 150.0
    """Transitions (engage, recovery, mode switch, safe law, latch): the force at the
    stick changes at most this fast, on both sides of the bus (the feel computer's
    take-over; the loader's blends and its plausibility rule for gradient commands)."""
    centring_speed_m_per_s: float = 0.1
    """Transitions: the spring centre travels from where the stick is held to its design
    centre at most this fast (so a released or held stick moves at most this fast)."""
    latch_fade_s: float = 0.5
    """The loader's latch-to-safe transition lasts at least this (longer where the force
    rate or the centring speed need it)."""
    disengage_fade_s: float = 0.5
    """An accepted DISENGAGE ramps the rendered law force down over this, never drops it."""
    disengage_force_limit_n: float = 10.0
    """A DISENGAGE while the loader renders more law force than this is refused as
    implausible: the feel computer always fades its force out before it disengages."""
    protocol: str = "dbc"
    """The loader's wire: ``dbc`` (the project's DBC, the virtual loader) or ``odrive``
    (ODrive CANSimple; the ``[odrive]`` section, ``loader_rt.odrive.config``),
    ``moteus`` (mjbots moteus over CAN FD; ``[moteus]``, ``loader_rt.moteus.config``) or
    ``cia402`` (CiA 402 drives over CANopen; ``[cia402]``, ``loader_rt.cia402.config``)."""


_LOADER_DEFAULTS = LoaderConfig()

FEEL_LIMITS = ("state_e2e_failure_limit", "sequence_break_limit", "send_failure_limit")
"""The feel computer's own limits (``[supervision]``): each defaults to the file's
``loader.e2e_failure_limit``, the one key that set them all before (and still sets the
loader's E2E limit), so older profiles load unchanged."""


@dataclass(frozen=True, slots=True)
class SupervisionSettings:
    """How the feel computer supervises each axis (``loader_rt.feel.supervision``): its
    timing and recovery policy, and its limits on what it receives and sends (the
    loader's own limits are in :class:`LoaderConfig`).

    The one declaration of these settings and their defaults: the feel computer's
    ``SupervisionConfig`` derives from it (adding the frame period and the stop's fade).
    """

    engage_timeout_s: float = 0.5
    """The loader must report engaged in the commanded mode within this of ENGAGE."""
    engage_retry_s: float = 0.1
    """ENGAGE is re-sent this often until the loader confirms."""
    mode_confirm_s: float = 0.2
    """The loader must report a newly commanded mode within this."""
    recover_hold_s: float = 1.0
    """Healthy loader state needed before an automatic recovery attempt."""
    rearm_attempts: int = 3
    """Automatic recovery attempts (re-arm or re-engage) before an operator is needed."""
    rearm_backoff: float = 2.0
    """Each attempt waits this many times longer than the previous one."""
    rearm_at_startup: bool = False
    """Re-arm a loader found latched at start-up without an operator (off: SIGUSR1 needed)."""
    rearm_latched: bool = True
    """Automatic attempts may re-arm a loader that latched a fault itself (its fault or
    watchdog bit). Off: such a latch waits for an operator (SIGUSR1); lost or bad data
    still recovers by re-engaging. The ODrive profile ships it off: a drive error
    (DRV_FAULT, the watchdog) is a hardware matter."""
    attempts_reset_s: float = 60.0
    """Recovery attempts are forgiven after this long RUNNING."""
    max_rx_frames_per_frame: int = 512
    """Frames read from the bus in one frame at most (flood control)."""
    state_e2e_failure_limit: int = _LOADER_DEFAULTS.e2e_failure_limit
    """Consecutive LoaderState frames of an axis that fail E2E (CRC, counter, length ...)
    before its data is bad (SAFE). TOML default: ``loader.e2e_failure_limit``."""
    sequence_break_limit: int = _LOADER_DEFAULTS.e2e_failure_limit
    """Breaks of a LoaderState id's alive-counter sequence within 1 s
    (``SEQUENCE_WINDOW_S`` of the loop) that make its data bad even with good frames
    between them (a replay or a second sender). TOML default: ``loader.e2e_failure_limit``."""
    send_failure_limit: int = _LOADER_DEFAULTS.e2e_failure_limit
    """Consecutive frames with a failed send (a full transmit queue) before every axis
    goes SAFE. TOML default: ``loader.e2e_failure_limit``."""


@dataclass(frozen=True)
class BusConfig:
    """How to open the CAN bus. Opened exactly as given (no python-can config files)."""

    interface: str = "virtual"
    channel: str = "loader-rt"
    bitrate: int = 1_000_000
    fd: bool = False
    """CAN FD (a moteus loader needs it): FD frames with bit-rate switch may be sent."""
    data_bitrate: int = 0
    """The FD data phase's bit rate [bit/s] (0: none, classic CAN or an FD bus without
    bit-rate switch); the bus budget times an FD frame's data phase at it."""
    load_limit: float = 0.8
    """Worst-case (stuffed) bus load above which the daemon refuses to start."""
    kwargs: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Profile:
    """A complete, validated configuration of the feel computer and its loader."""

    name: str
    description: str
    period_s: float
    """Feel-computer frame period ``T``."""
    mode: CommandMode
    axes: tuple[AxisConfig, ...]
    loader: LoaderConfig = field(default_factory=LoaderConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    fade_out_s: float = 0.5
    state_timeout_s: float = 0.05
    """Loader state older than this is lost: the feel computer sends the safe command."""
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)
    flight: tuple[tuple[str, Any], ...] = field(default=(), compare=False)
    odrive: tuple[tuple[str, Any], ...] = field(default=(), compare=False)
    """The ``[odrive]`` table as read: parsed and validated against the profile by
    ``loader_rt.odrive.config.odrive_config`` before anything opens."""
    moteus: tuple[tuple[str, Any], ...] = field(default=(), compare=False)
    """The ``[moteus]`` table as read (``loader_rt.moteus.config.moteus_config``)."""
    cia402: tuple[tuple[str, Any], ...] = field(default=(), compare=False)
    """The ``[cia402]`` table as read (``loader_rt.cia402.config.cia402_config``)."""
    """The ``[flight]`` table as read (nested tables as dicts): parsed and validated by
    ``loader_rt.flight.config.flight_config_from_dict`` before anything engages."""
    gradient_refresh_s: float = 0.02
    """Gradient mode: ``GradientCmd`` is sent when its content changes and at least
    every this long (the loader's command watchdog is fed by it)."""
    gradient_min_period_s: float = 0.0
    """Gradient mode: on-change ``GradientCmd`` at most every this long (0: every
    frame). Bounds the message's worst-case rate for the bus budget."""
    compensated: bool = False
    """Legacy wire mode (``ForceCmd``) with the compensated force law of
    ``loader_rt.feel.compensated`` (TOML and CLI: ``mode = "compensated"``)."""

    @property
    def feel_mode(self) -> str:
        """``legacy``, ``gradient`` or ``compensated``: the law the feel computer runs."""
        return "compensated" if self.compensated else self.mode.name.lower()


    def axis(self, axis: Axis) -> AxisConfig:
        """The configuration of ``axis``; ``ConfigError`` if the profile lacks it."""
        for a in self.axes:
            if a.axis is axis:
                return a
        raise ConfigError(f"profile {self.name!r} has no axis {axis.label!r}")

    def replace(self, **changes: Any) -> Profile:
        """A validated copy with top-level fields changed."""
        return validate(dataclasses.replace(self, **changes))

    def replace_axes(self, **changes: Any) -> Profile:
        """A validated copy with the same fields changed on every axis."""
        axes = tuple(dataclasses.replace(a, **changes) for a in self.axes)
        return validate(dataclasses.replace(self, axes=axes))


# --------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class Range:
    """The allowed values of one numeric key (a row of :data:`RANGES`)."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    """``lo`` itself is not allowed (``(lo, hi]``)."""
    hi_open: bool = False
    integer: bool = False
    """A TOML integer (and a Python ``int``, not a ``bool``)."""

    def describe(self) -> str:
        """``(0, 1] s``-style text for error messages."""
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        unit = f" {self.unit}" if self.unit else ""
        return f"{left}{self.lo:g}, {self.hi:g}{right}{unit}"

    def check(self, where: str, value: object) -> None:
        """``ConfigError`` naming ``where`` unless ``value`` is of the right type and range."""
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where} must be an integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        v = float(value)
        below = v <= self.lo if self.lo_open else v < self.lo
        above = v >= self.hi if self.hi_open else v > self.hi
        if math.isnan(v) or below or above:
            raise ConfigError(f"{where} must be in {self.describe()}, got {value!r}")


def _r(lo: float, hi: float, unit: str = "", **kw: Any) -> Range:
    return Range(lo, hi, unit, **kw)


DBC_MAX_GRADIENT_N_PER_M = 25_000.0
"""The DBC's GradientCmd range: a plausibility ceiling above it could never be sent."""
DBC_MAX_DAMPING_N_S_PER_M = 2_500.0
"""The DBC's GradientCmd damping range."""


#: Numeric keys and their ranges. Top-level keys by name, the others as
#: ``loader.<key>``, ``bus.<key>`` and ``axes.<key>`` (every axis). A new numeric
#: field needs a row here (tests/test_config.py checks that every field has one).
RANGES: dict[str, Range] = {
    "period_s": _r(0, 1, "s", lo_open=True),
    "fade_out_s": _r(0, 10, "s"),
    "state_timeout_s": _r(0, 1, "s", lo_open=True),
    "loader.sample_period_s": _r(0, 1, "s", lo_open=True),
    "loader.inner_rate_hz": _r(0, 200_000, "Hz", lo_open=True),
    "loader.transport_delay_s": _r(0, 1, "s"),
    "loader.watchdog_timeout_s": _r(0, 1, "s", lo_open=True),
    "loader.e2e_failure_limit": _r(1, 14, integer=True),
    "loader.fade_in_s": _r(0, 10, "s"),
    "loader.safe_gradient_n_per_m": _r(0, DBC_MAX_GRADIENT_N_PER_M, "N/m", lo_open=True),
    "loader.safe_damping_n_s_per_m": _r(0, DBC_MAX_DAMPING_N_S_PER_M, "N s/m", lo_open=True),
    "loader.max_gradient_n_per_m": _r(0, DBC_MAX_GRADIENT_N_PER_M, "N/m", lo_open=True),
    "loader.max_damping_n_s_per_m": _r(0, DBC_MAX_DAMPING_N_S_PER_M, "N s/m", lo_open=True),
    "loader.command_step_limit_n": _r(0, 400, "N", lo_open=True),
    "loader.implausible_limit": _r(1, 10, integer=True),
    "loader.max_force_rate_n_per_s": _r(0, 2000, "N/s", lo_open=True),
    "loader.centring_speed_m_per_s": _r(0, 0.5, "m/s", lo_open=True),
    "loader.latch_fade_s": _r(0, 10, "s"),
    "loader.disengage_fade_s": _r(0, 10, "s"),
    "loader.disengage_force_limit_n": _r(0, 50, "N", lo_open=True),
    "loader.state_period_s": _r(0, 0.5, "s"),
    "gradient_refresh_s": _r(0, 0.5, "s", lo_open=True),
    "gradient_min_period_s": _r(0, 0.5, "s"),
    "bus.load_limit": _r(0, 1, lo_open=True),
    "supervision.engage_timeout_s": _r(0, 10, "s", lo_open=True),
    "supervision.engage_retry_s": _r(0, 10, "s", lo_open=True),
    "supervision.mode_confirm_s": _r(0, 10, "s"),
    "supervision.recover_hold_s": _r(0, 3600, "s"),
    "supervision.rearm_attempts": _r(0, 100, integer=True),
    "supervision.rearm_backoff": _r(1, 10),
    "supervision.attempts_reset_s": _r(0, 86400, "s", lo_open=True),
    "supervision.max_rx_frames_per_frame": _r(8, 4096, integer=True),
    "supervision.state_e2e_failure_limit": _r(1, 14, integer=True),
    "supervision.sequence_break_limit": _r(1, 14, integer=True),
    "supervision.send_failure_limit": _r(1, 14, integer=True),
    "bus.bitrate": _r(1, 10_000_000, "bit/s", integer=True),
    "bus.data_bitrate": _r(0, 16_000_000, "bit/s", integer=True),
    "axes.mass_kg": _r(0, 1000, "kg", lo_open=True),
    "axes.hardware_damping_n_s_per_m": _r(0, 1e5, "N s/m"),
    "axes.gradient_n_per_m": _r(0, 1e7, "N/m"),
    "axes.software_damping_n_s_per_m": _r(0, 1e5, "N s/m"),
    "axes.bob_weight_n_per_g": _r(0, 1e4, "N/g"),
    "axes.nz_c1_g": _r(-10, 10, "g"),
    "axes.nz_c2_g_per_rad": _r(0, 100, "g/rad"),
    "axes.gearing_rad_per_m": _r(0, 1000, "rad/m"),
    "axes.actuator_lag_s": _r(0, 10, "s"),
    "axes.zeta": _r(0, 2, lo_open=True, hi_open=True),
    "axes.force_limit_n": _r(0, 1e5, "N", lo_open=True),
    "axes.slew_limit_n_per_s": _r(0, math.inf, "N/s", lo_open=True),
    "axes.travel_m": _r(0, 2, "m", lo_open=True),
    "axes.stop_gradient_n_per_m": _r(0, 1e8, "N/m"),
    "axes.friction_n": _r(0, 1e4, "N"),
    "axes.breakout_n": _r(0, 1e4, "N"),
    "axes.dead_band_m": _r(0, 1, "m"),
}

#: Flags: must be ``bool`` (a TOML bool).
FLAGS = frozenset({"loader.ideal_continuous", "bus.fd", "supervision.rearm_at_startup",
                   "supervision.rearm_latched",
                   "compensated"})

#: Text keys: must be ``str`` (a TOML string); those marked required non-empty.
TEXTS = {"name": False, "description": False, "bus.interface": True, "bus.channel": True,
         "loader.protocol": True}

PROTOCOLS = ("dbc", "odrive", "moteus", "cia402")
"""``loader.protocol``'s choices."""

#: Inner servo steps per loader sample, at most: beyond, the plant cannot keep real time.
MAX_INNER_STEPS_PER_SAMPLE = 1000
#: Inner servo steps per second summed over the axes, at most: an inner step costs
#: ~1 us of CPython on this class of machine (``tools/bench_inner_rate.py``: 0.9-1.1 us
#: at 100 kHz-1 MHz on three axes, 2026-12-19), and ``loader-rt plant`` on one axis
#: (2-core VM at load 3.3) overran 0.26 % of its samples at 100 kHz, 1.3 % at 200 kHz,
#: 14 % at 300 kHz. One axis up to 200 kHz, three up to 66 kHz (the profiles: 10 kHz).
MAX_INNER_STEPS_PER_S = 200_000


def _check_table(obj: object, prefix: str, where: str) -> None:
    """Check every field of the dataclass ``obj`` that has a row in the tables."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        key = f"{prefix}{f.name}"
        value = getattr(obj, f.name)
        at = f"{where}{f.name}"
        if key in RANGES:
            RANGES[key].check(at, value)
        elif key in FLAGS:
            if not isinstance(value, bool):
                raise ConfigError(f"{at} must be true or false, got {value!r}")
        elif key in TEXTS:
            if not isinstance(value, str):
                raise ConfigError(f"{at} must be a string, got {value!r}")
            if TEXTS[key] and not value:
                raise ConfigError(f"{at} must not be empty")


def _validate_axis(a: AxisConfig, where: str) -> None:
    _check_table(a, "axes.", f"{where}.")
    if a.breakout_n and a.breakout_n < a.friction_n:
        raise ConfigError(f"{where}.breakout_n must be >= friction_n (or 0 for none)")
    if a.dead_band_m >= a.travel_m:
        raise ConfigError(f"{where}.dead_band_m must be smaller than travel_m")
    if a.gradient_table:
        pts = a.gradient_table
        if not all(len(p) == 2 and all(isinstance(c, int | float) and not isinstance(c, bool)
                                       and math.isfinite(c) for c in p) for p in pts):
            raise ConfigError(f"{where}.gradient_table points must be finite [position_m, force_n]")
        xs = [p[0] for p in pts]
        if len(xs) < 2 or any(b <= a_ for a_, b in itertools.pairwise(xs)):
            raise ConfigError(
                f"{where}.gradient_table needs at least two points with increasing position"
            )


WATCHDOG_MARGIN = 2.0
"""The loader's watchdog timeout must be at least this many command refresh periods:
one lost refresh frame (or one frame of scheduling jitter) never trips it."""


def _whole(ratio: float) -> bool:
    return abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1


MAX_DEFAULT_STATE_PERIOD_S = 0.005
"""The default state period is at most this. The DBC's LoaderState cycle is 1 ms, so a
receiver that knows only the DBC (a monitor without the loader's configuration) can
count lost states from the 4-bit alive counter only across gaps shorter than 14.5
cycles; and at the paper's frame periods (T = 1/64 .. 1/16 s) at least three states
arrive per frame, so the feel computer's E2E receiver (INITIAL, then SyncCounterInit = 2
good frames) trusts the sequence after the same frame as when every sample was sent:
engagement starts on the same frame."""


def state_period_s(profile: Profile) -> float:
    """The ``LoaderState`` period in force.

    ``loader.state_period_s`` if set; by default one state per frame ``T``, or, for
    ``T`` above :data:`MAX_DEFAULT_STATE_PERIOD_S`, ``T / m`` with the smallest whole
    ``m`` that is a whole number of loader samples and at most that long (every
    sample if ``T`` is not a whole number of samples). Either way a state is sent at
    every frame instant ``nT`` of the lockstep, so the feel computer reads the state
    it read when the loader reported every sample.

    A period longer than ``T`` is a gradient-mode budget (the loader renders the
    spring from its own position, brief section 6); in legacy and compensated mode the
    force law needs a state every frame, so the period is at most ``T`` there.
    """
    t, sample = profile.period_s, profile.loader.sample_period_s
    s = profile.loader.state_period_s
    if not s:
        per_frame = t / sample
        n = round(per_frame)
        if abs(per_frame - n) > 1e-6 or n < 1:
            return sample
        s = sample
        for m in range(1, n + 1):
            if n % m == 0 and t / m <= MAX_DEFAULT_STATE_PERIOD_S + 1e-12:
                s = t / m
                break
    if profile.mode is not CommandMode.GRADIENT or profile.compensated:
        return min(s, t)
    return s


def state_samples(profile: Profile) -> int:
    """Loader samples per ``LoaderState`` frame (the loader reports every k-th sample)."""
    return max(1, round(state_period_s(profile) / profile.loader.sample_period_s))


def state_frames(profile: Profile) -> int:
    """Feel-computer frames per ``LoaderState`` (1 when states come at least per frame)."""
    return max(1, round(state_period_s(profile) / profile.period_s))


def frames_every(period_s: float, frame_period_s: float) -> int:
    """Frames between two sends of a message due every ``period_s`` (at least 1).

    ``max(1, round(period_s / frame_period_s))``, the one decimation rule: a DBC cycle
    time is the contract's fastest rate, so a message is never sent more often than
    once a frame, and a slower one (GradientCentre 10 ms, Control 20 ms) every so many
    frames. The sender (:class:`loader_rt.rates.RatePlan`), the budget and the monitor
    use it. ``ValueError`` for a frame period that is not positive and finite.
    """
    if not (frame_period_s > 0 and math.isfinite(frame_period_s)):
        raise ValueError(f"frame period must be positive, got {frame_period_s!r}")
    return max(1, round(period_s / frame_period_s))


def command_refresh_s(profile: Profile) -> float:
    """The longest gap between two commands the watchdog sees: the gradient refresh
    (rounded to whole frames, as the loop sends it) or one frame (legacy)."""
    t = profile.period_s
    return max(t, frames_every(profile.gradient_refresh_s, t) * t)


def _validate_rates(profile: Profile) -> None:
    """The bus-budget rules: state period, command refresh and the watchdog."""
    lc, t = profile.loader, profile.period_s
    s = state_period_s(profile)
    if not lc.state_period_s:
        return _validate_refresh(profile)  # the default is valid by construction
    if not _whole(s / lc.sample_period_s):
        raise ConfigError(f"loader.state_period_s {s:g} s must be a whole number of loader "
                          f"samples (loader.sample_period_s {lc.sample_period_s:g} s)")
    if not (_whole(s / t) or _whole(t / s)):
        raise ConfigError(f"loader.state_period_s {s:g} s and the frame period {t:g} s must "
                          "divide one another (states land on frame instants)")
    if s > t + 1e-12 and s > profile.state_timeout_s / 2 + 1e-12:
        raise ConfigError(f"loader.state_period_s {s:g} s must be at most half of "
                          f"state_timeout_s ({profile.state_timeout_s:g} s): one lost state "
                          "must not make the axis stale")
    _validate_refresh(profile)


def _validate_refresh(profile: Profile) -> None:
    lc, t = profile.loader, profile.period_s
    if profile.gradient_min_period_s > profile.gradient_refresh_s:
        raise ConfigError("gradient_min_period_s must not exceed gradient_refresh_s")
    refresh = command_refresh_s(profile)
    # commands every frame (legacy, or a refresh of one frame) are the contract as it
    # was; a refresh of several frames must leave the watchdog its margin
    if refresh > t + 1e-12 and lc.watchdog_timeout_s < WATCHDOG_MARGIN * refresh - 1e-12:
        raise ConfigError(
            f"loader.watchdog_timeout_s {lc.watchdog_timeout_s:g} s must be at least "
            f"{WATCHDOG_MARGIN:g} x the command refresh period ({refresh:g} s): a refresh "
            "frame lost or late would trip the watchdog")


def validate(profile: Profile) -> Profile:
    """Check every value of ``profile``; return it unchanged or raise ``ConfigError``.

    Types and ranges come from :data:`RANGES`, :data:`FLAGS` and :data:`TEXTS`;
    the cross-field rules follow.
    """
    _check_table(profile, "", "")
    if not isinstance(profile.mode, CommandMode):
        raise ConfigError(f"mode must be a CommandMode, got {profile.mode!r}")
    _validate_axes(profile.axes)
    _validate_loader(profile)
    _check_table(profile.supervision, "supervision.", "supervision.")
    if profile.compensated and profile.mode is not CommandMode.LEGACY:
        raise ConfigError("the compensated law streams legacy force commands (mode legacy)")
    _validate_bus(profile.bus)
    return profile


def _validate_axes(axes: tuple[AxisConfig, ...]) -> None:
    if not axes:
        raise ConfigError("a profile needs at least one axis")
    seen: set[Axis] = set()
    for a in axes:
        if a.axis in seen:
            raise ConfigError(f"axis {a.axis.label!r} is configured twice")
        seen.add(a.axis)
        _validate_axis(a, f"axes.{a.axis.label}")


def _validate_loader(profile: Profile) -> None:
    """The loader's table, its sample period and inner rate, the rates (the bus-budget
    rules), its safe law's limits (in this order: the first error found is the one
    reported)."""
    lc = profile.loader
    _check_table(lc, "loader.", "loader.")
    if lc.protocol not in PROTOCOLS:
        raise ConfigError(f"loader.protocol must be one of {', '.join(PROTOCOLS)}, "
                          f"got {lc.protocol!r}")
    if lc.sample_period_s > profile.period_s:
        raise ConfigError("loader.sample_period_s must not exceed the frame period period_s")
    per_s = lc.inner_rate_hz * len(profile.axes)
    if per_s > MAX_INNER_STEPS_PER_S:
        raise ConfigError(
            f"loader.inner_rate_hz {lc.inner_rate_hz:g} Hz x {len(profile.axes)} axes is "
            f"{per_s:.0f} inner steps per second (at most {MAX_INNER_STEPS_PER_S}: ~1 us "
            "a step here, tools/bench_inner_rate.py; the plant could not keep real time)")
    steps = lc.sample_period_s * lc.inner_rate_hz
    if steps > MAX_INNER_STEPS_PER_SAMPLE:
        raise ConfigError(
            f"loader.inner_rate_hz {lc.inner_rate_hz:g} Hz is {steps:.0f} inner steps per "
            f"loader sample (at most {MAX_INNER_STEPS_PER_SAMPLE}: the plant could not keep "
            "real time)"
        )
    _validate_rates(profile)
    if lc.safe_gradient_n_per_m > lc.max_gradient_n_per_m:
        raise ConfigError("loader.safe_gradient_n_per_m must not exceed max_gradient_n_per_m")
    if lc.safe_damping_n_s_per_m > lc.max_damping_n_s_per_m:
        raise ConfigError("loader.safe_damping_n_s_per_m must not exceed max_damping_n_s_per_m")


def _validate_bus(bus: BusConfig) -> None:
    if not isinstance(bus.interface, str) or not bus.interface:
        raise ConfigError("bus.interface must be set (e.g. 'socketcan', 'virtual', 'remote')")
    _check_table(bus, "bus.", "bus.")
    if not isinstance(bus.kwargs, tuple) or not all(
        isinstance(kv, tuple) and len(kv) == 2 and isinstance(kv[0], str) for kv in bus.kwargs
    ):
        raise ConfigError(f"bus.kwargs must be a table of name = value, got {bus.kwargs!r}")
    if bus.data_bitrate and not bus.fd:
        raise ConfigError(f"bus.data_bitrate {bus.data_bitrate} needs bus.fd = true (a data "
                          "phase bit rate is CAN FD's)")
    if bus.data_bitrate and bus.data_bitrate < bus.bitrate:
        raise ConfigError(f"bus.data_bitrate {bus.data_bitrate} must be at least bus.bitrate "
                          f"{bus.bitrate} (the bit-rate switch speeds the data phase up)")


# --------------------------------------------------------------------------- loading

_AXIS_FIELDS = {f.name for f in dataclasses.fields(AxisConfig)} - {"axis"}
_LOADER_FIELDS = {f.name for f in dataclasses.fields(LoaderConfig)}
_BUS_FIELDS = {f.name for f in dataclasses.fields(BusConfig)}
_SUPERVISION_FIELDS = {f.name for f in dataclasses.fields(SupervisionSettings)}
_TOP_FIELDS = {f.name for f in dataclasses.fields(Profile)} - {"compensated"}
"""(``compensated`` is ``mode = "compensated"`` in TOML.)"""

#: Largest config file read (a profile is a few hundred bytes).
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of tables and arrays accepted in a config (a profile needs 4:
#: ``[flight.axes.pitch.schedule]`` and its arrays of points).
MAX_TOML_DEPTH = 16


def check_keys(where: str, given: dict[str, Any], allowed: set[str]) -> None:
    """``ConfigError`` naming the first key of ``given`` not in ``allowed`` (and the allowed)."""
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})"
        )


def axis_tables(prefix: str, tables: dict[str, Any], allowed: set[str]
                ) -> Iterator[tuple[Axis, str, dict[str, Any]]]:
    """``(axis, "prefix.label", table)`` for each ``[prefix.<pitch|roll|yaw>]`` table,
    the axis name, the table type and its keys checked (``ConfigError`` naming it)."""
    for label, values in tables.items():
        try:
            axis = Axis.parse(label)
        except ValueError as err:
            raise ConfigError(f"{prefix}: {err}") from None
        where = f"{prefix}.{label}"
        if not isinstance(values, dict):
            raise ConfigError(f"{where} must be a table")
        check_keys(where, values, allowed)
        yield axis, where, values


def number(where: str, value: Any) -> float:
    """``value`` as a float if it is a TOML number (not a bool), else ``ConfigError``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    return float(value)


def in_range(where: str, value: Any, lo: float, hi: float, *, lo_open: bool = True) -> float:
    """A TOML number in ``(lo, hi]`` (``[lo, hi]`` without ``lo_open``), else a one-line
    ``ConfigError`` (the drive sections' values)."""
    v = number(where, value)
    if math.isnan(v) or (v <= lo if lo_open else v < lo) or v > hi:
        left = "(" if lo_open else "["
        raise ConfigError(f"{where} must be in {left}{lo:g}, {hi:g}], got {value!r}")
    return v


def integer(where: str, value: Any, lo: int, hi: int) -> int:
    """A TOML integer (not a bool) in ``lo..hi``, else a one-line ``ConfigError``."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{where} must be an integer {lo}..{hi}, got {value!r}")
    return value


def flag(where: str, value: Any) -> bool:
    """A TOML bool, else a one-line ``ConfigError``."""
    if not isinstance(value, bool):
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    return value


def _table(where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table, got {value!r}")
    return value


def _convert(key: str, where: str, value: Any) -> Any:
    """A TOML value for ``key`` (a :data:`RANGES`/:data:`FLAGS`/:data:`TEXTS` name),
    type-checked; floats are made ``float`` (TOML ``1`` for ``1.0`` is fine)."""
    if key in RANGES:
        if RANGES[key].integer:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where} must be an integer, got {value!r}")
            return value
        return number(where, value)
    if key in FLAGS:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if key in TEXTS and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    return value


def _section(data: dict[str, Any], name: str, allowed: set[str]) -> dict[str, Any]:
    """The ``[name]`` table, keys checked and values converted."""
    values = _table(name, data.get(name, {}))
    check_keys(name, values, allowed)
    out = {}
    for key, value in values.items():
        if name == "bus" and key == "kwargs":
            kwargs = _table("bus.kwargs", value)
            out[key] = tuple(sorted(kwargs.items()))
        else:
            out[key] = _convert(f"{name}.{key}", f"{name}.{key}", value)
    return out


def from_dict(data: dict[str, Any], *, default_name: str = "config") -> Profile:
    """Build and validate a :class:`Profile` from parsed TOML (types checked strictly)."""
    check_keys("top level", data, _TOP_FIELDS)
    if "period_s" not in data:
        raise ConfigError("period_s is required (the feel-computer frame period)")
    mode, compensated = _mode(data.get("mode", "legacy"))
    axes = _axes(data.get("axes"))
    top = {key: _convert(key, key, value) for key, value in data.items()
           if key not in _SECTIONS}
    top.setdefault("name", default_name)
    top.setdefault("description", "")
    loader = LoaderConfig(**_section(data, "loader", _LOADER_FIELDS))
    bus = BusConfig(**_section(data, "bus", _BUS_FIELDS))
    supervision = _section(data, "supervision", _SUPERVISION_FIELDS)
    for key in FEEL_LIMITS:  # the one key that set them all before
        supervision.setdefault(key, loader.e2e_failure_limit)
    profile = Profile(
        mode=mode, axes=axes, loader=loader, bus=bus,
        supervision=SupervisionSettings(**supervision),
        compensated=compensated, flight=_flight_table(data.get("flight")),
        odrive=_raw_table("odrive", data.get("odrive")),
        moteus=_raw_table("moteus", data.get("moteus")),
        cia402=_raw_table("cia402", data.get("cia402")), **top,
    )
    return validate(profile)


_SECTIONS = ("mode", "axes", "loader", "bus", "supervision", "flight", "odrive", "moteus",
             "cia402")
"""Top-level keys that are not plain values."""


def _mode(text: Any) -> tuple[CommandMode, bool]:
    """The wire mode and whether the law is the compensated one, from ``mode``."""
    if isinstance(text, str) and text.lower() == "compensated":
        return CommandMode.LEGACY, True
    if not isinstance(text, str) or text.upper() not in CommandMode.__members__:
        raise ConfigError(f"mode must be 'legacy', 'gradient' or 'compensated', got {text!r}")
    return CommandMode[text.upper()], False


def _axes(tables: Any) -> tuple[AxisConfig, ...]:
    """The ``[axes.<pitch|roll|yaw>]`` tables, sorted by axis."""
    if not isinstance(tables, dict) or not tables:
        raise ConfigError("[axes.<pitch|roll|yaw>] tables are required")
    axes = []
    for axis, where, values in axis_tables("axes", tables, _AXIS_FIELDS):
        for required in ("mass_kg", "hardware_damping_n_s_per_m", "gradient_n_per_m"):
            if required not in values:
                raise ConfigError(f"{where}.{required} is required")
        kwargs: dict[str, Any] = {
            key: _gradient_table(where, value) if key == "gradient_table"
            else _convert(f"axes.{key}", f"{where}.{key}", value)
            for key, value in values.items()}
        axes.append(AxisConfig(axis=axis, **kwargs))
    return tuple(sorted(axes, key=lambda a: a.axis))


def _gradient_table(where: str, value: Any) -> tuple[tuple[float, float], ...]:
    """``[[position_m, force_n], ...]`` as pairs of floats (their order is validated)."""
    try:
        points = tuple((number(where, p[0]), number(where, p[1])) for p in value
                       if len(p) == 2)
        if len(points) != len(value):
            raise IndexError
    except (TypeError, ValueError, IndexError, KeyError):
        raise ConfigError(
            f"{where}.gradient_table must be a list of [position_m, force_n] pairs"
        ) from None
    return points


def _flight_table(value: Any) -> tuple[tuple[str, Any], ...]:
    return _raw_table("flight", value)


def _raw_table(name: str, value: Any) -> tuple[tuple[str, Any], ...]:
    """A section parsed by its own package (``[flight]``, ``[odrive]``), as read."""
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise ConfigError(f"{name} must be a table ([{name}])")
    return tuple(value.items())


def profile_names() -> list[str]:
    """Names of the built-in profiles."""
    folder = resources.files("loader_rt.profiles")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_profile(name: str) -> Profile:
    """A built-in profile by name; ``ConfigError`` listing the choices if unknown."""
    if name not in profile_names():
        raise ConfigError(
            f"unknown profile {name!r} (built-in: {', '.join(profile_names())})"
        )
    text = resources.files("loader_rt.profiles").joinpath(f"{name}.toml").read_text("utf-8")
    return _parse(text, where=f"profile {name}", default_name=name)


def load_config(path: str | Path) -> Profile:
    """A profile from a TOML file; ``ConfigError`` if unreadable or invalid."""
    p = Path(path)
    return _parse(_read_bounded(p), where=str(p), default_name=p.stem)


def read_bounded_bytes(p: Path, *, what: str = "config",
                       limit_bytes: int = MAX_CONFIG_BYTES) -> bytes:
    """The bytes of ``p``: a regular file of at most ``limit_bytes``.

    Opened non-blocking so that a FIFO cannot stall start-up; devices (``/dev/zero``),
    FIFOs and directories are refused before anything is read, and never more than
    ``limit_bytes + 1`` bytes are read (a file growing under us is refused too).
    ``what`` names the input in the one-line ``ConfigError`` (``config``,
    ``csv:FILE`` ...).
    """
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise ConfigError(f"cannot read {what} {str(p)!r}: {err.strerror}") from err
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"{what} {str(p)!r} is not a regular file")
        if info.st_size > limit_bytes:
            raise ConfigError(
                f"{what} {str(p)!r} is {info.st_size} bytes (at most {limit_bytes})"
            )
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            data = f.read(limit_bytes + 1)
    except OSError as err:
        raise ConfigError(f"cannot read {what} {str(p)!r}: {err.strerror}") from err
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > limit_bytes:
        raise ConfigError(f"{what} {str(p)!r} is larger than {limit_bytes} bytes")
    return data


def _read_bounded(p: Path) -> str:
    """The text of ``p``: a regular file of at most :data:`MAX_CONFIG_BYTES`, UTF-8."""
    data = read_bounded_bytes(p)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"config {str(p)!r} is not UTF-8 text: {err.reason}") from None


def _depth(data: Any) -> int:
    """Nesting depth of a parsed TOML document (tables and arrays), without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth > MAX_TOML_DEPTH:
            break
        children = value.values() if isinstance(value, dict) else value
        stack.extend((v, depth + 1) for v in children if isinstance(v, dict | list))
    return deepest


def _parse(text: str, *, where: str, default_name: str) -> Profile:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where}: invalid TOML: {err}") from err
    except RecursionError:  # tomllib recurses per nested array or inline table
        raise ConfigError(f"{where}: nested deeper than {MAX_TOML_DEPTH} levels "
                          "(arrays and tables)") from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise ConfigError(f"{where}: nested deeper than {MAX_TOML_DEPTH} levels "
                          "(arrays and tables)")
    try:
        return from_dict(data, default_name=default_name)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
