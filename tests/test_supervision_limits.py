"""The feel computer's own limits (``[supervision]``): bad LoaderState frames in a row,
sequence breaks within a second, frames with a failed send. Each is its own key and
drives its own behaviour; absent, each is the file's ``loader.e2e_failure_limit`` (the
one key that set all of them before, and still sets the loader's E2E limit).

The behaviours are injected on the feel computer's real (virtual python-can) bus, in
process on the simulated clock: state frames corrupted or dropped on their way in, a
transmit queue that refuses frames."""

from __future__ import annotations

import dataclasses
import errno
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from loader_rt.config import FEEL_LIMITS, Profile, load_config, load_profile, profile_names
from loader_rt.errors import ConfigError
from loader_rt.feel.supervision import EventKind, SupervisionConfig
from loader_rt.messages import Axis, LoaderState
from loader_rt.testing.faults import Fault, Run, run_in_process

DMS = load_profile("dms-pitch")
AT_S = 2.0

TOML = """\
period_s = 0.03125
[axes.pitch]
mass_kg = 1.0
hardware_damping_n_s_per_m = 10.0
gradient_n_per_m = 1000.0
[loader]
sample_period_s = 0.0009765625
e2e_failure_limit = 7
[supervision]
{supervision}
"""


def _load(tmp_path: Path, supervision: str = "") -> Profile:
    f = tmp_path / "limits.toml"
    f.write_text(TOML.format(supervision=supervision))
    return load_config(f)


@pytest.mark.parametrize("name", profile_names())
def test_built_in_profiles_keep_their_limits(name: str) -> None:
    """Every built-in profile loads unchanged: its feel-side limits are its loader's."""
    p = load_profile(name)
    for key in FEEL_LIMITS:
        assert getattr(p.supervision, key) == p.loader.e2e_failure_limit, key


def test_absent_limits_take_loader_e2e_failure_limit(tmp_path: Path) -> None:
    p = _load(tmp_path)
    assert p.loader.e2e_failure_limit == 7
    assert [getattr(p.supervision, k) for k in FEEL_LIMITS] == [7, 7, 7]
    cfg = SupervisionConfig.from_profile(p)
    assert [getattr(cfg, k) for k in FEEL_LIMITS] == [7, 7, 7]


def test_each_limit_is_its_own_key(tmp_path: Path) -> None:
    p = _load(tmp_path, "state_e2e_failure_limit = 2\nsend_failure_limit = 11")
    sv = p.supervision
    assert (sv.state_e2e_failure_limit, sv.sequence_break_limit, sv.send_failure_limit) == (
        2, 7, 11)
    assert p.loader.e2e_failure_limit == 7  # the loader's own limit is untouched


@pytest.mark.parametrize("key", FEEL_LIMITS)
@pytest.mark.parametrize("value", ["0", "15", "2.5", "true", '"5"'])
def test_bad_limits_are_refused_in_one_line(tmp_path: Path, key: str, value: str) -> None:
    with pytest.raises(ConfigError, match=rf"supervision\.{key}") as err:
        _load(tmp_path, f"{key} = {value}")
    assert "\n" not in str(err.value)


# --------------------------------------------------------------------------- behaviour


class _StateFilter:
    """The feel computer's bus, with the pitch LoaderState frames received from
    ``AT_S`` on passed through ``pattern(n, data)`` (n counts them from 0): the data
    to deliver, or None to drop the frame."""

    def __init__(self, run: Run, pattern: Callable[[int, bytes], bytes | None]) -> None:
        assert run.loop is not None
        self.bus, self.clock, self.pattern = run.loop.link.bus, run.loop.clock, pattern
        self.state_id = run.loop.codec.frame_id(LoaderState, Axis.PITCH)
        self.channel_info = "state-filter test bus"
        self.n = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout=timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while True:
            msg = self.bus.recv(timeout=timeout)
            if msg is None or msg.arbitration_id != self.state_id or self.clock.now() < AT_S:
                return msg
            data = self.pattern(self.n, bytes(msg.data))
            self.n += 1
            if data is not None:
                msg.data = bytearray(data)
                return msg


class _FullQueue:
    """The feel computer's bus refusing every send from ``AT_S`` on (ENOBUFS)."""

    def __init__(self, run: Run) -> None:
        assert run.loop is not None
        self.bus, self.clock = run.loop.link.bus, run.loop.clock
        self.channel_info = "full-queue test bus"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.clock.now() >= AT_S:
            raise can.CanOperationError("Transmit buffer full", error_code=errno.ENOBUFS)
        self.bus.send(msg, timeout=timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout=timeout)


def _run(profile: Profile, wrap: Callable[[Run], Any]) -> Run:
    def setup(run: Run) -> None:
        assert run.loop is not None
        run.loop.link.bus = wrap(run)  # the DBC link's bus, wrapped

    fault = Fault("limits", "", lambda run, t: None, lambda run: ("", True), setup=setup,
                  duration_s=AT_S + 1.0, cross_process=False)
    return run_in_process(fault, profile)


def _with(**limits: Any) -> Profile:
    # a loader watchdog slower than any of the counts, so the count under test acts first
    loader = dataclasses.replace(DMS.loader, watchdog_timeout_s=0.5, e2e_failure_limit=5)
    return DMS.replace(loader=loader,
                       supervision=dataclasses.replace(DMS.supervision, **limits))


def _first(run: Run, kind: EventKind) -> float | None:
    times = [t for t in run.event_times((kind,)) if t >= AT_S]
    return min(times) if times else None


def _corrupt_runs_of(bad: int) -> Callable[[int, bytes], bytes | None]:
    """``bad`` state frames with a broken CRC, then one good one, over and over."""
    def pattern(n: int, data: bytes) -> bytes | None:
        return data if n % (bad + 1) == bad else bytes([data[0] ^ 0xFF]) + data[1:]
    return pattern


@pytest.mark.parametrize(("limit", "fault"), [(2, True), (3, False)])
def test_state_e2e_failure_limit_counts_bad_states_in_a_row(limit: int, fault: bool) -> None:
    """Runs of two corrupt states: a fault at a limit of 2, none at 3 (the loader's key
    stays 5 in both: it is not what the feel computer counts)."""
    run = _run(_with(state_e2e_failure_limit=limit, sequence_break_limit=14),
               lambda r: _StateFilter(r, _corrupt_runs_of(2)))
    t = _first(run, EventKind.E2E_FAILURES)
    assert run.loop is not None and run.loop.rx_errors["crc"] > 20
    if fault:
        assert t is not None and t - AT_S <= 2 * DMS.period_s + 1e-9
    else:
        assert t is None and run.first_fault_s(AT_S) is None


def _drop_four_of_eight(n: int, data: bytes) -> bytes | None:
    """Four states lost in a row every eight: the counter jumps past P01's window."""
    return None if n % 8 < 4 else data


@pytest.mark.parametrize("limit", [2, 9])
def test_sequence_break_limit_counts_breaks_within_a_second(limit: int) -> None:
    """One sequence break per eight states: the fault comes after ``limit`` breaks,
    whatever the state and loader limits."""
    run = _run(_with(sequence_break_limit=limit, state_e2e_failure_limit=14),
               lambda r: _StateFilter(r, _drop_four_of_eight))
    assert run.loop is not None and run.loop.rx_errors["sequence"] >= limit
    t = _first(run, EventKind.E2E_FAILURES)
    per_break_s = DMS.period_s  # eight states a frame (256 Hz): one break a frame
    assert t is not None
    assert (limit - 1) * per_break_s - 1e-9 <= t - AT_S <= (limit + 1) * per_break_s + 1e-9


@pytest.mark.parametrize("limit", [2, 12])
def test_send_failure_limit_counts_frames_with_a_failed_send(limit: int) -> None:
    run = _run(_with(send_failure_limit=limit), _FullQueue)
    t = _first(run, EventKind.SEND_FAILURES)
    assert t is not None
    frames = (t - AT_S) / DMS.period_s
    assert limit - 1 - 1e-9 <= frames <= limit + 1e-9
