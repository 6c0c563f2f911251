"""Pilot input models: the stick force a pilot applies, as a function of time.

Time is seconds since the loader started (the virtual loader's first sample).
Every model satisfies :class:`loader_rt.plant.dynamics.PilotForce`; the integrator
applies discontinuities (a step) at their exact instant and interpolates the rest
linearly between inner steps (first-order hold).

Text syntax, shared with ``loader-rt run --input`` (:func:`parse_input`):

- ``none``                      no pilot force
- ``step:20``                   20 N from t = 0 (synchronised to a frame instant)
- ``step:20@0.012``             20 N from t = 0.012 s (arbitrary offset)
- ``step:20@async``             only with ``async_time_s``: the caller's instant
- ``sine:10@1.0``               10 N amplitude at 1 Hz
- ``chirp:10@0.1-5:20``         10 N, linear sweep 0.1 -> 5 Hz over 20 s, then 0
- ``csv:FILE``                  recorded profile (columns ``time_s``, ``force_n``),
                                linear interpolation, held after the end

Pure apart from :func:`read_profile_csv`, which reads a file (bounded: size, line
length, rows).
"""

from __future__ import annotations

import bisect
import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from loader_rt.config import read_bounded_bytes
from loader_rt.errors import ConfigError
from loader_rt.plant.dynamics import ZERO_PILOT, ConstantPilot, PilotForce

__all__ = [
    "ZERO_PILOT",
    "Chirp",
    "ConstantPilot",
    "PilotInput",
    "RecordedProfile",
    "Sine",
    "Step",
    "parse_input",
    "read_profile_csv",
]

PilotInput = PilotForce
"""Any pilot input model (the protocol the dynamics integrate)."""


@dataclass(frozen=True, slots=True)
class Step:
    """``amplitude_n`` from ``t_step_s`` on, zero before."""

    amplitude_n: float
    t_step_s: float = 0.0
    asynchronous: bool = False
    """Parsed from ``@async`` (case II: the caller's instant between loader samples):
    what the run reports as its case, decided once here, never by reading the text
    again."""

    def force_n(self, t_s: float) -> float:
        """Force at ``t_s`` (the new value at ``t_step_s``)."""
        return self.amplitude_n if t_s >= self.t_step_s else 0.0

    def left_force_n(self, t_s: float) -> float:
        """Force just before ``t_s``."""
        return self.amplitude_n if t_s > self.t_step_s else 0.0

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """The step instant if it lies inside ``(t0_s, t1_s)``."""
        return (self.t_step_s,) if t0_s < self.t_step_s < t1_s else ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """True unless the step falls inside ``(t0_s, t1_s)``."""
        return not (t0_s < self.t_step_s < t1_s)

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        """0 until the step, the amplitude after it (see :func:`~loader_rt.plant.dynamics.flat_span`)."""
        if t0_s >= self.t_step_s:
            return self.amplitude_n, math.inf
        return 0.0, self.t_step_s


@dataclass(frozen=True, slots=True)
class Sine:
    """``amplitude_n sin(2 pi frequency_hz (t - start_s))`` from ``start_s`` on."""

    amplitude_n: float
    frequency_hz: float
    start_s: float = 0.0

    def force_n(self, t_s: float) -> float:
        """Force at ``t_s``."""
        if t_s <= self.start_s:
            return 0.0
        return self.amplitude_n * math.sin(2.0 * math.pi * self.frequency_hz * (t_s - self.start_s))

    def left_force_n(self, t_s: float) -> float:
        """Continuous: same as :meth:`force_n`."""
        return self.force_n(t_s)

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """None (continuous)."""
        return ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """Only before it starts."""
        return t1_s <= self.start_s or self.amplitude_n == 0.0

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        """0 before the start, then nothing promised (``0 sin`` may be ``-0.0``)."""
        return (0.0, self.start_s) if t0_s < self.start_s else None


@dataclass(frozen=True, slots=True)
class Chirp:
    """Linear frequency sweep ``f0_hz -> f1_hz`` over ``duration_s`` from ``start_s``; 0 after."""

    amplitude_n: float
    f0_hz: float
    f1_hz: float
    duration_s: float
    start_s: float = 0.0

    def force_n(self, t_s: float) -> float:
        """Force at ``t_s``."""
        tau = t_s - self.start_s
        if tau <= 0.0 or tau >= self.duration_s:
            return 0.0
        rate = (self.f1_hz - self.f0_hz) / self.duration_s
        return self.amplitude_n * math.sin(2.0 * math.pi * (self.f0_hz * tau + 0.5 * rate * tau * tau))

    def left_force_n(self, t_s: float) -> float:
        """Force just before ``t_s`` (differs from :meth:`force_n` only at the end)."""
        tau = t_s - self.start_s
        if tau <= 0.0 or tau > self.duration_s:
            return 0.0
        rate = (self.f1_hz - self.f0_hz) / self.duration_s
        return self.amplitude_n * math.sin(2.0 * math.pi * (self.f0_hz * tau + 0.5 * rate * tau * tau))

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """The end of the sweep (the force drops to 0) if inside ``(t0_s, t1_s)``."""
        end = self.start_s + self.duration_s
        return (end,) if t0_s < end < t1_s else ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """Only outside the sweep."""
        return t1_s <= self.start_s or t0_s >= self.start_s + self.duration_s

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        """0 before the sweep and after it (both of :meth:`force_n`'s and
        :meth:`constant_between`'s tests of the end hold from ``t0_s`` on)."""
        if self.duration_s <= 0.0:
            return None
        if t0_s < self.start_s:
            return 0.0, self.start_s
        if (t0_s >= self.start_s + self.duration_s
                and t0_s - self.start_s >= self.duration_s):
            return 0.0, math.inf
        return None


@dataclass(frozen=True, slots=True)
class RecordedProfile:
    """A recorded force profile: linear interpolation, first/last value held outside."""

    times_s: tuple[float, ...]
    forces_n: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.times_s or len(self.times_s) != len(self.forces_n):
            raise ConfigError("recorded profile needs at least one (time_s, force_n) row")
        if any(b <= a for a, b in itertools.pairwise(self.times_s)):
            raise ConfigError("recorded profile: time_s must be strictly increasing")
        if not all(math.isfinite(v) for v in (*self.times_s, *self.forces_n)):
            raise ConfigError("recorded profile: time_s and force_n must be finite")

    def force_n(self, t_s: float) -> float:
        """Linearly interpolated force at ``t_s``."""
        ts, fs = self.times_s, self.forces_n
        if t_s <= ts[0]:
            return fs[0]
        if t_s >= ts[-1]:
            return fs[-1]
        i = bisect.bisect_right(ts, t_s)
        t0, t1 = ts[i - 1], ts[i]
        return fs[i - 1] + (fs[i] - fs[i - 1]) * (t_s - t0) / (t1 - t0)

    def left_force_n(self, t_s: float) -> float:
        """Continuous: same as :meth:`force_n`."""
        return self.force_n(t_s)

    def breaks(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """None (continuous; its kinks are resolved by the inner steps)."""
        return ()

    def constant_between(self, t0_s: float, t1_s: float) -> bool:
        """Before the first or after the last sample, or on a flat segment."""
        ts, fs = self.times_s, self.forces_n
        if t1_s <= ts[0] or t0_s >= ts[-1]:
            return True
        i0 = max(0, bisect.bisect_right(ts, t0_s) - 1)
        i1 = min(len(ts) - 1, bisect.bisect_left(ts, t1_s))
        return all(f == fs[i0] for f in fs[i0:i1 + 1])

    def flat_until(self, t0_s: float) -> tuple[float, float] | None:
        """The first value before the first sample, the last one after the last."""
        ts, fs = self.times_s, self.forces_n
        if t0_s >= ts[-1]:
            return fs[-1], math.inf
        if t0_s < ts[0]:
            return fs[0], ts[0]
        return None


#: Largest pilot profile read (``csv:FILE``): 16 MiB holds the most rows read
#: (``MAX_PROFILE_ROWS``) written with 8-9 significant digits.
MAX_PROFILE_BYTES = 16 << 20
#: Most rows read (a 1 kHz recording of over 8 minutes).
MAX_PROFILE_ROWS = 500_000
#: Longest line (two numbers and a few more columns fit many times over).
MAX_PROFILE_LINE_CHARS = 1024


def read_profile_csv(path: str | Path) -> RecordedProfile:
    """Read a recorded force profile from CSV (``time_s``, ``force_n``; header optional).

    With a header the columns are found by name; without one the first two columns
    are time and force. ``ConfigError`` names the file and line of any problem.
    Bounded where it is read: a regular file of at most :data:`MAX_PROFILE_BYTES`
    (``csv:/dev/zero`` is refused before a byte is read), lines of at most
    :data:`MAX_PROFILE_LINE_CHARS`, at most :data:`MAX_PROFILE_ROWS` rows.
    """
    p = Path(path)
    what = f"--input csv:{p}"
    data = read_bounded_bytes(p, what="--input csv file", limit_bytes=MAX_PROFILE_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what}: not UTF-8 text: {err.reason}") from None
    lines = text.splitlines()
    for number, text_line in enumerate(lines, start=1):
        if len(text_line) > MAX_PROFILE_LINE_CHARS:
            raise ConfigError(f"{what}: line {number} is {len(text_line)} characters "
                              f"(at most {MAX_PROFILE_LINE_CHARS})")
    rows = [r for r in csv.reader(lines) if r and any(c.strip() for c in r)]
    if not rows:
        raise ConfigError(f"{what}: no rows (need time_s, force_n columns)")
    it, iff, start = 0, 1, 0
    head = [c.strip().lower() for c in rows[0]]
    try:
        float(head[0])
    except ValueError:
        if "time_s" not in head or "force_n" not in head:
            raise ConfigError(f"{what}: header must name time_s and force_n columns") from None
        it, iff, start = head.index("time_s"), head.index("force_n"), 1
    if len(rows) - start > MAX_PROFILE_ROWS:
        raise ConfigError(f"{what}: {len(rows) - start} rows (at most {MAX_PROFILE_ROWS})")
    times: list[float] = []
    forces: list[float] = []
    for line, row in enumerate(rows[start:], start=start + 1):
        try:
            times.append(float(row[it]))
            forces.append(float(row[iff]))
        except (ValueError, IndexError):
            raise ConfigError(f"{what}: row {line}: need numeric time_s and force_n") from None
    try:
        return RecordedProfile(tuple(times), tuple(forces))
    except ConfigError as err:
        raise ConfigError(f"{what}: {err}") from None


def _num(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"pilot input {spec!r}: {what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ConfigError(f"pilot input {spec!r}: {what} must be finite, got {text!r}")
    return value


def parse_input(
    spec: str, *, async_time_s: float | None = None, base_dir: str | Path | None = None
) -> PilotInput:
    """Build a pilot input from its text form (see the module docstring).

    Parameters
    ----------
    spec
        ``none``, ``step:A[@T|@async]``, ``sine:A@F``, ``chirp:A@F0-F1:D`` or ``csv:FILE``.
    async_time_s
        Instant used for ``step:A@async`` (the daemon passes half a frame period before
        a loader sample); ``@async`` is refused without it.
    base_dir
        Directory that a relative ``csv:FILE`` is resolved against.

    Raises
    ------
    ConfigError
        One line naming what is wrong.
    """
    text = spec.strip()
    kind, sep, rest = text.partition(":")
    kind = kind.lower()
    if kind in ("none", "zero", "0") and not sep:
        return ZERO_PILOT
    if not sep or not rest:
        raise ConfigError(
            f"pilot input {spec!r}: expected none, step:A[@T], sine:A@F, chirp:A@F0-F1:D "
            "or csv:FILE"
        )
    if kind == "step":
        return _step(rest, spec, async_time_s)
    if kind == "sine":
        return _sine(rest, spec)
    if kind == "chirp":
        return _chirp(rest, spec)
    if kind == "csv":
        path = Path(rest)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        return read_profile_csv(path)
    raise ConfigError(
        f"pilot input {spec!r}: unknown kind {kind!r} (use none, step, sine, chirp or csv)"
    )


def _step(rest: str, spec: str, async_time_s: float | None) -> Step:
    """``step:A``, ``step:A@T`` or ``step:A@async`` (any case and spacing)."""
    amp_text, at, when = rest.partition("@")
    amp = _num(amp_text, "step amplitude (N)", spec)
    if not at:
        return Step(amp, 0.0)
    if when.strip().lower() == "async":
        if async_time_s is None:
            raise ConfigError(f"pilot input {spec!r}: @async needs the frame timing "
                              "(only the feel-computer daemon accepts it)")
        return Step(amp, async_time_s, asynchronous=True)
    t = _num(when, "step time (s)", spec)
    if t < 0:
        raise ConfigError(f"pilot input {spec!r}: step time must be >= 0 s")
    return Step(amp, t)


def _sine(rest: str, spec: str) -> Sine:
    """``sine:A@F``."""
    amp_text, at, freq_text = rest.partition("@")
    if not at:
        raise ConfigError(f"pilot input {spec!r}: expected sine:AMPLITUDE_N@FREQUENCY_HZ")
    freq = _num(freq_text, "sine frequency (Hz)", spec)
    if freq <= 0:
        raise ConfigError(f"pilot input {spec!r}: sine frequency must be positive")
    return Sine(_num(amp_text, "sine amplitude (N)", spec), freq)


def _chirp(rest: str, spec: str) -> Chirp:
    """``chirp:A@F0-F1:D``."""
    amp_text, at, sweep = rest.partition("@")
    freqs, colon, dur_text = sweep.partition(":")
    f0_text, dash, f1_text = freqs.partition("-")
    if not (at and colon and dash):
        raise ConfigError(f"pilot input {spec!r}: expected chirp:AMPLITUDE_N@F0_HZ-F1_HZ:"
                          "DURATION_S")
    f0 = _num(f0_text, "chirp start frequency (Hz)", spec)
    f1 = _num(f1_text, "chirp end frequency (Hz)", spec)
    dur = _num(dur_text, "chirp duration (s)", spec)
    if f0 < 0 or f1 < 0:
        raise ConfigError(f"pilot input {spec!r}: chirp frequencies must be >= 0 Hz")
    if dur <= 0:
        raise ConfigError(f"pilot input {spec!r}: chirp duration must be positive")
    return Chirp(_num(amp_text, "chirp amplitude (N)", spec), f0, f1, dur)
