"""The CiA 402 pieces that need no bus: the drive state machine held against canopen's
own 402 master tables (``canopen.profiles.p402.State402``), the units and factors, the
``[cia402]`` refusals, the wire contract's budget (SYNC, RPDO, TPDOs, heartbeats) and
the shipped EDS (loads in canopen without a warning, from the built wheel too)."""

from __future__ import annotations

import io
import logging
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
from canopen.objectdictionary.eds import import_eds
from canopen.profiles.p402 import State402
from cia402_bench import base, profile
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.canopen_net import EDS_NAME, eds_text, object_dictionary
from loader_rt.cia402.config import cia402_config
from loader_rt.cia402.contract import Cia402Contract
from loader_rt.cia402.objects import (
    RPDO1,
    TPDO1,
    TPDO2,
    State,
    command_of,
    emcy_text,
    state_of,
    statusword,
    transition,
)
from loader_rt.config import from_dict, load_profile
from loader_rt.errors import ConfigError
from loader_rt.rates import configured_budget
from loader_rt.runtime.links import wire_contract

PROFILE = load_profile("dms-pitch-cia402")
DRIVE = cia402_config(PROFILE).axes[PROFILE.axes[0].axis]
UNITS = DRIVE.units


# ------------------------------------------------------------------ the state machine
def _upstream(name: str) -> State:
    return State[name.replace(" ", "_")]


@pytest.mark.parametrize(("edge", "cw"), [
    pytest.param(edge, cw, id=f"{edge[0]}->{edge[1]}")
    for edge, cw in State402.TRANSITIONTABLE.items()
    if edge[0] not in ("START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE")])
def test_transitions_are_canopens(edge: tuple[str, str], cw: int) -> None:
    """Every commanded transition of canopen's 402 master lands where it expects (a
    fault reset is the rising edge of bit 7, sent from FAULT)."""
    assert transition(_upstream(edge[0]), command_of(cw)) is _upstream(edge[1])


@pytest.mark.parametrize("state", list(State), ids=lambda s: s.name)
def test_statusword_reads_as_canopens_state(state: State) -> None:
    word = statusword(state)
    upstream = [name for name, (mask, value) in State402.SW_MASK.items() if word & mask == value]
    assert upstream == [state.label] and state_of(word) is state


def test_emcy_codes_are_named() -> None:
    assert emcy_text(0x8130) == "EMCY 0x8130 (life guard error or heartbeat error)"
    assert emcy_text(0x2311) == "EMCY 0x2311 (current)"  # unlisted: its class (table 21)
    assert emcy_text(0x4310) == "EMCY 0x4310 (excess temperature (drive))"


# ------------------------------------------------------------------ units
@given(st.floats(-150.0, 150.0))
def test_force_round_trips_within_half_a_per_mille(force_n: float) -> None:
    lsb = abs(UNITS.force_n(1))
    assert lsb == pytest.approx(0.4e-3 * 2 * math.pi / 0.05, rel=1e-12)  # 0.4 mNm at 0.05 m/turn
    assert abs(UNITS.force_n(UNITS.permille(force_n)) - force_n) <= lsb / 2 + 1e-12


@pytest.mark.parametrize("direction", [1, -1])
def test_force_sign_follows_the_drive_scale(direction: int) -> None:
    """A loader force +F opposing +x is a torque of sign -d (the ODrive link's mapping);
    a stick at +x reads +x whatever the direction."""
    u = cia402_config(profile(direction=direction)).axes[PROFILE.axes[0].axis].units
    assert math.copysign(1, u.permille(10.0)) == -direction
    assert u.position_m(u.increments(0.01)) == pytest.approx(0.01, abs=u.metres_per_increment)
    assert u.velocity_m_per_s(u.velocity_units(-0.3)) == pytest.approx(-0.3, abs=1e-6)
    # 20-bit encoder: 2**20 increments a turn of 0.05 m
    assert u.increments(0.05) == direction * 2 ** 20


# ------------------------------------------------------------------ refusals
def _bad(change: Any) -> Any:
    data = base()
    change(data)
    return data


def _set(path: str, value: Any) -> Any:
    def change(data: dict[str, Any]) -> None:
        *head, last = path.split(".")
        for key in head:
            data = data[key]
        data[last] = value
    return change


@pytest.mark.parametrize(("change", "needle"), [
    (_set("mode", "gradient"), "mode 'gradient' is not supported with protocol \"cia402\""),
    (_set("cia402.axes.pitch.max_torque_permille", 2000), "beyond max_torque_permille 2000"),
    (_set("cia402.axes.pitch.consumer_time_ms", 50), "at least two frames"),
    (_set("cia402.axes.pitch.consumer_time_ms", 200), "longer than the profile's bound"),
    (_set("cia402.axes.pitch.heartbeat_ms", 40), "at most half of state_timeout_s"),
    (_set("cia402.axes.pitch.node_id", 127), "already the host's"),
    (_set("cia402.axes.pitch.node_id", 0), "node_id must be an integer 1..127"),
    (_set("cia402.axes.pitch.abort_connection", "ignore"), "abort_connection must be one of"),
    (_set("cia402.axes.pitch.metres_per_increment", 0.0), "metres_per_increment must be in"),
    (_set("cia402.axes.pitch.rated_torque", 400), "unknown key 'rated_torque'"),
    (_set("cia402.axes", {}), "[cia402.axes.<pitch|roll|yaw>] tables are required"),
    (_set("loader.state_period_s", 0.0), "loader.state_period_s must be the frame period"),
], ids=["gradient", "torque", "consumer-short", "consumer-long", "heartbeat", "host-id",
        "node-0", "abort", "factor", "unknown", "no-axes", "state-period"])
def test_bad_cia402_values_are_one_line_refusals(change: Any, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        cia402_config(from_dict(_bad(change)))
    assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_compensated_is_accepted_and_other_protocols_refused() -> None:
    assert cia402_config(PROFILE.replace(compensated=True)).axes
    with pytest.raises(ConfigError, match="does not use the CiA 402 protocol"):
        cia402_config(load_profile("dms-pitch"))


# ------------------------------------------------------------------ the budget
def test_budget_counts_sync_rpdo_tpdos_and_heartbeats() -> None:
    """Every frame: SYNC (0 bytes), the host's heartbeat (1), RPDO1 (4), TPDO1 and TPDO2
    (6 each); the drive's heartbeat every 10 ms. Loads by hand: a classic 11-bit frame is
    47 + 8 n bits unstuffed."""
    contract = wire_contract(PROFILE)
    assert isinstance(contract, Cia402Contract)
    budget = configured_budget(PROFILE, contract)
    got = {m.name: (m.period_s, m.bits) for m in budget.shares}
    t = PROFILE.period_s
    assert got == {"SYNC": (t, 47), "Heartbeat_host127": (t, 55), "RPDO1_node1": (t, 79),
                   "TPDO1_node1": (t, 95), "TPDO2_node1": (t, 95),
                   "Heartbeat_node1": (0.01, 55)}
    by_hand = ((47 + 55 + 79 + 95 + 95) / t + 55 / 0.01) / 1e6
    assert budget.typical == pytest.approx(by_hand, rel=1e-12)
    ids = {m.name: m.frame_id for m in contract.messages()}
    assert ids == {"SYNC": 0x80, "Heartbeat_host127": 0x77F, "RPDO1_node1": 0x201,
                   "TPDO1_node1": 0x181, "TPDO2_node1": 0x281, "Heartbeat_node1": 0x701}
    assert [e.bits for e in RPDO1] == [16, 16] and sum(e.bits for e in TPDO1 + TPDO2) == 96


# ------------------------------------------------------------------ the EDS
def test_eds_loads_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    """No log warning from canopen's parser (and, filterwarnings = error, no Python
    warning); every object the link maps has the access and mappability it needs."""
    with caplog.at_level(logging.DEBUG, logger="canopen"):
        od = object_dictionary(1)
    assert [r for r in caplog.records if r.levelno >= logging.WARNING] == []
    for entry in (*RPDO1, *TPDO1, *TPDO2):
        var = od[entry.object_index]
        assert var.pdo_mappable and len(var) == entry.bits
    assert od[0x6040].writable and od[0x6071].writable and not od[0x6041].writable
    assert od[0x1016][1].writable and od[0x6007].writable and od[0x1017].writable
    assert od[0x1400][1].default == 0x201 and od[0x1801][1].default == 0x281
    assert od[0x1000].default & 0xFFFF == 402 and od[0x6502].default & 0x200


def test_eds_ships_in_the_wheel(tmp_path: Path) -> None:
    """Built as a user installs it (pip wheel, no network; from a copy of the sources, so
    setuptools' build/ stays out of the work tree): the EDS and the profile are in the
    wheel and the EDS read from it loads in canopen."""
    root = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"
    shutil.copytree(root / "loader_rt", src / "loader_rt",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(root / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path), str(src)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("loader_rt-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assert "loader_rt/profiles/dms-pitch-cia402.toml" in names
        text = zf.read(f"loader_rt/data/{EDS_NAME}").decode("utf-8")
    assert text == eds_text()
    assert import_eds(io.StringIO(text), 3)[0x1800][1].default == 0x183
    # imported from the wheel itself (zipimport): importlib.resources finds the EDS there
    code = ("import loader_rt.canopen_net as c; print(c.__file__); "
            "print(c.object_dictionary(3)[0x1800][1].default)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, cwd=tmp_path,  # (not the work tree: -c puts cwd first)
                         env={**os.environ, "PYTHONPATH": str(wheel)}).stdout.split()
    assert out == [f"{wheel}/loader_rt/canopen_net.py", str(0x183)]


@given(st.sampled_from(list(State)), st.lists(st.integers(0, 0xFFFF), max_size=12))
def test_no_controlword_sequence_skips_switched_on_or_leaves_fault_unreset(
        start: State, words: list[int]) -> None:
    """Whatever the host sends: OPERATION ENABLED is entered only from SWITCHED ON or
    QUICK STOP ACTIVE (transitions 4 and 16), and FAULT is left only by a fault reset."""
    state = start
    for cw in words:
        cmd = command_of(cw)
        new = transition(state, cmd)
        if new is State.OPERATION_ENABLED and state is not State.OPERATION_ENABLED:
            assert state in (State.SWITCHED_ON, State.QUICK_STOP_ACTIVE)
        if state is State.FAULT and new is not State.FAULT:
            assert cmd is not None and cw & 0x80 and new is State.SWITCH_ON_DISABLED
        state = new
