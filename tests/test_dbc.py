"""The DBC itself: strict load, ``cantools dump``, the project's conventions, bit budget, bus load.

Checked on cantools' parse of the file, not through the codec, except where
the codec's figures are compared with the ones computed here.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from importlib import resources
from pathlib import Path

import cantools
import pytest

import loader_rt.codec as codec_module
from loader_rt.codec import Codec, frame_bits
from loader_rt.config import RANGES
from loader_rt.errors import CodecError
from loader_rt.messages import CommandMode, ControlRequest

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "control_loader.dbc"
DB = cantools.database.load_file(DBC, strict=True)
MESSAGES = DB.messages
E2E = {"Crc", "AliveCounter"}
AXES = ("Pitch", "Roll", "Yaw")
PER_AXIS = ("LoaderState", "GradientCmd", "ForceCmd", "GradientCentre", "Control")
BY_NAME = {m.name: m for m in MESSAGES}


def _attr(obj: object, name: str) -> object:
    return obj.dbc.attributes[name].value if name in obj.dbc.attributes else None  # type: ignore[attr-defined]


def _enum_label(obj: object, name: str) -> str:
    definition = DB.dbc.attribute_definitions[name]
    value = _attr(obj, name)
    return str(definition.default_value if value is None else definition.choices[value])


def _ids(messages: list) -> list[str]:  # type: ignore[type-arg]
    return [m.name for m in messages]


# ----------------------------------------------------------------- loading
def test_loads_in_strict_mode_and_has_every_frame() -> None:
    expected = {f"{kind}_{axis}" for kind in PER_AXIS for axis in AXES} | {"FeelTiming", "FeelConfig"}
    assert set(BY_NAME) == expected
    assert {n.name for n in DB.nodes} == {"FeelComputer", "Loader", "Monitor"}


def test_cantools_dump_is_clean() -> None:
    exe = Path(sys.executable).with_name("cantools")
    result = subprocess.run([str(exe), "dump", str(DBC)], capture_output=True, text=True,
                            check=False, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    for name in BY_NAME:
        assert f"Name:           {name}" in result.stdout


def test_packaged_copy_is_the_same_file() -> None:
    link = ROOT / "loader_rt" / "data" / "control_loader.dbc"
    assert link.is_symlink()
    assert not Path(link.readlink()).is_absolute()  # relative: survives a moved checkout
    assert link.resolve() == DBC.resolve()
    packaged = resources.files("loader_rt") / "data" / "control_loader.dbc"
    assert packaged.read_text("utf-8") == DBC.read_text("utf-8")


# ----------------------------------------------------------------- conventions
@pytest.mark.parametrize("msg", MESSAGES, ids=_ids(MESSAGES))
def test_every_signal_has_a_unit_or_is_an_enum_or_e2e(msg: cantools.database.Message) -> None:
    for sig in msg.signals:
        assert sig.unit or sig.choices or sig.name in E2E, f"{msg.name}.{sig.name} has no unit"
        assert sig.minimum is not None and sig.maximum is not None, f"{msg.name}.{sig.name}"
        assert sig.minimum < sig.maximum
        assert sig.comment, f"{msg.name}.{sig.name} has no comment"


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids(MESSAGES))
def test_every_frame_is_e2e_protected(msg: cantools.database.Message) -> None:
    # every frame here is safety relevant (commands, state, engage/disengage, timing)
    assert _enum_label(msg, "E2EProfile") == "P01"
    crc = msg.get_signal_by_name("Crc")
    counter = msg.get_signal_by_name("AliveCounter")
    # Profile 1 layout as autosar-e2e implements it: CRC byte 0, counter low nibble of byte 1
    assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == (0, 8, "little_endian", False)
    assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)
    assert (counter.minimum, counter.maximum) == (0, 14)
    data_id = _attr(msg, "E2EDataId")
    assert isinstance(data_id, int)
    assert 0 < data_id <= 0xFFFF


def test_data_ids_are_unique() -> None:
    ids = [_attr(m, "E2EDataId") for m in MESSAGES]
    assert len(set(ids)) == len(ids)


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids(MESSAGES))
def test_signals_do_not_overlap_and_fit_the_frame(msg: cantools.database.Message) -> None:
    used = 0
    for sig in msg.signals:
        assert sig.byte_order == "little_endian"
        bits = ((1 << sig.length) - 1) << sig.start
        assert used & bits == 0, f"{msg.name}.{sig.name} overlaps"
        used |= bits
    assert used < 1 << (8 * msg.length)
    assert msg.length <= 8  # classic CAN
    assert not msg.is_extended_frame
    assert 0 <= msg.frame_id <= 0x7FF


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids(MESSAGES))
def test_raw_range_covers_min_max(msg: cantools.database.Message) -> None:
    for sig in msg.signals:
        raw_lo = (sig.minimum - sig.offset) / sig.scale
        raw_hi = (sig.maximum - sig.offset) / sig.scale
        rep_lo, rep_hi = ((-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
                          if sig.is_signed else (0, (1 << sig.length) - 1))
        assert rep_lo <= raw_lo + 1e-6 and raw_hi - 1e-6 <= rep_hi, f"{msg.name}.{sig.name}"


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids(MESSAGES))
def test_cycle_time_declared(msg: cantools.database.Message) -> None:
    assert msg.cycle_time is not None and msg.cycle_time > 0


def test_cycle_times_and_senders() -> None:
    for axis in AXES:
        assert BY_NAME[f"LoaderState_{axis}"].cycle_time == 1  # every loader sample
        assert BY_NAME[f"LoaderState_{axis}"].senders == ["Loader"]
        # on change with a refresh: the cycle time is the refresh, the longest gap,
        # well inside the loader's default 100 ms watchdog (at least twice)
        grad = BY_NAME[f"GradientCmd_{axis}"]
        assert grad.cycle_time == 20
        assert _enum_label(grad, "GenMsgSendType") == "OnChangeWithRefresh"
        assert 2 * grad.cycle_time <= 100
        assert BY_NAME[f"ForceCmd_{axis}"].cycle_time == 1
        # the trim centre is faster than the command's refresh, slower than a frame
        assert 1 < BY_NAME[f"GradientCentre_{axis}"].cycle_time < grad.cycle_time
        for kind in ("GradientCmd", "ForceCmd", "GradientCentre", "Control"):
            assert BY_NAME[f"{kind}_{axis}"].senders == ["FeelComputer"]
    assert BY_NAME["FeelTiming"].senders == ["FeelComputer"]
    assert BY_NAME["FeelConfig"].senders == ["FeelComputer"]
    assert BY_NAME["FeelConfig"].cycle_time == 1000  # announced on start, then 1 Hz


def test_state_and_commands_have_priority_over_control_and_timing() -> None:
    fast = [m.frame_id for m in MESSAGES if m.name.split("_")[0] in
            ("LoaderState", "GradientCmd", "ForceCmd", "GradientCentre")]
    slow = [m.frame_id for m in MESSAGES if m.name.split("_")[0] in ("Control", "FeelTiming",
                                                                            "FeelConfig")]
    assert max(fast) < min(slow)


@pytest.mark.parametrize(("signal", "enum_type"), [
    ("Mode", CommandMode), ("Request", ControlRequest)], ids=["Mode", "Request"])
def test_value_tables_match_the_python_enums(signal: str, enum_type: type) -> None:
    tables = [m.get_signal_by_name(signal).choices for m in MESSAGES
              if signal in [s.name for s in m.signals]]
    assert tables
    for choices in tables:
        assert {int(k): str(v).upper() for k, v in choices.items()} == \
            {int(e): e.name for e in enum_type}  # type: ignore[attr-defined]


# ----------------------------------------------------------------- resolution
def _sig(message: str, signal: str) -> cantools.database.can.Signal:
    return BY_NAME[message].get_signal_by_name(signal)


@pytest.mark.parametrize(("message", "signal", "resolution", "low", "high"), [
    ("LoaderState_Pitch", "Position", 10e-6, -0.3, 0.3),
    ("GradientCentre_Pitch", "Centre", 10e-6, -0.3, 0.3),
    ("LoaderState_Pitch", "Force", 0.05, -500.0, 500.0),
    ("ForceCmd_Pitch", "Force", 0.05, -500.0, 500.0),
    ("GradientCmd_Pitch", "OffsetForce", 0.05, -500.0, 500.0),
    ("LoaderState_Pitch", "Velocity", 1e-3, -3.0, 3.0),
    ("GradientCmd_Pitch", "Gradient", 1.0, 0.0, 20_000.0),
    ("GradientCmd_Pitch", "Damping", 1.0, 0.0, 2_000.0),
], ids=lambda v: str(v))
def test_resolution_and_range_requirements(message: str, signal: str, resolution: float,
                                           low: float, high: float) -> None:
    for axis in AXES:
        sig = _sig(message.replace("Pitch", axis), signal)
        assert sig.scale <= resolution * (1 + 1e-9)
        assert sig.minimum <= low and sig.maximum >= high


def test_bit_budget_x0_does_not_fit_the_gradient_frame() -> None:
    payload_bits = 64 - 8 - 4  # 8-byte frame minus E2E P01 CRC and counter

    def bits(span: float, step: float) -> int:
        return math.ceil(math.log2(span / step + 1))

    # at the required resolutions, even with coarse K and b (1 N/m, 1 N s/m)
    needed = bits(0.6, 10e-6) + bits(1000.0, 0.05) + bits(20_000.0, 1.0) + bits(2_000.0, 1.0)
    assert needed == 16 + 15 + 15 + 11 == 57
    assert needed > payload_bits
    # the gradient frame as designed is full, the centre lives elsewhere
    grad = BY_NAME["GradientCmd_Pitch"]
    assert sum(s.length for s in grad.signals if s.name not in E2E) == payload_bits
    assert "Centre" not in [s.name for s in grad.signals]


# ----------------------------------------------------------------- bus load
def test_frame_bits_against_the_classic_figures() -> None:
    # Davis et al. (2007): 8-byte standard frame worst case 135 bits, 0-byte 55
    assert frame_bits(8) == 111
    assert frame_bits(8, worst_case=True) == 135
    assert frame_bits(0, worst_case=True) == 55
    assert frame_bits(4, worst_case=True) == 95
    with pytest.raises(ValueError, match="dlc"):
        frame_bits(9)


def _load(mode: str | None, worst: bool, cycle_ms: dict[str, float] | None = None) -> float:
    """Bus load computed here from the DBC, independently of the codec (``cycle_ms``
    overrides the cycle time of messages whose name starts with a key)."""
    total = 0.0
    for m in MESSAGES:
        streamed = _enum_label(m, "StreamedInMode")
        if mode is not None and streamed not in ("Any", mode):
            continue
        bits = 47 + 8 * m.length + ((34 + 8 * m.length - 1) // 4 if worst else 0)
        cycle = next((v for k, v in (cycle_ms or {}).items() if m.name.startswith(k)),
                     m.cycle_time)
        total += bits * 1000.0 / cycle
    return total / float(_attr(DB, "Baudrate"))  # type: ignore[arg-type]


@pytest.mark.parametrize(("mode", "worst", "expected"), [
    # by hand: + FeelConfig, DLC 8 at 1 Hz = 111 bits/s (135 worst case)
    # GradientCmd at its 20 ms refresh: 3 x 111 x 50 = 16650 bit/s (20250 worst case)
    ("Gradient", False, 0.394011), ("Gradient", True, 0.478635),
    ("Legacy", False, 0.590661), ("Legacy", True, 0.714885),
    (None, False, 0.631011), (None, True, 0.763635),
], ids=["gradient", "gradient-worst", "legacy", "legacy-worst", "both", "both-worst"])
def test_bus_load(mode: str | None, worst: bool, expected: float) -> None:
    load = _load(mode, worst)
    assert load == pytest.approx(expected, abs=1e-9)
    codec_mode = None if mode is None else CommandMode[mode.upper()]
    assert Codec().contract.bus_load(codec_mode, worst_case=worst) == pytest.approx(load, rel=1e-12)


def test_bus_load_below_100_percent_with_headroom_in_every_mode() -> None:
    assert _attr(DB, "Baudrate") == 1_000_000
    for mode in ("Legacy", "Gradient"):
        worst = _load(mode, worst=True)
        assert worst < 1.0
        assert 1.0 - worst >= 0.10, f"{mode}: only {100 * (1 - worst):.1f} % headroom"
    # the old contract (GradientCmd every 1 ms frame) in gradient mode: 86.3 % worst
    # case, and streaming both command kinds at that rate would not fit at all
    assert _load("Gradient", True, {"GradientCmd": 1}) == pytest.approx(0.863385, abs=1e-9)
    assert _load(None, worst=True, cycle_ms={"GradientCmd": 1}) > 1.0


def test_stated_bus_load_figures_match_the_computation() -> None:
    figures = [f"{100 * _load(m, w):.1f} %" for m in ("Gradient", "Legacy", None)
               for w in (False, True)]
    figures.append(f"{100 * (1 - _load('Gradient', True)):.1f} % headroom")
    bus_comment = DB.buses[0].comment if DB.buses else ""
    docstring = codec_module.__doc__ or ""
    for figure in figures:
        assert figure in bus_comment, figure
        assert figure in re.sub(r"\s+", " ", docstring), figure
    # the configured figures of the bus comment: the old contract and the three-axis
    # profile's budget (LoaderState 4 ms, GradientCmd at most every 4 ms)
    old = [_load("Gradient", w, {"GradientCmd": 1}) for w in (False, True)]
    new = [_load("Gradient", w, {"GradientCmd": 4, "LoaderState": 4}) for w in (False, True)]
    assert f"{100 * old[0]:.1f} % / {100 * old[1]:.1f} %" in bus_comment
    assert f"{100 * new[0]:.1f} % / {100 * new[1]:.1f} %" in bus_comment
    assert f"{200 * new[1]:.1f} % worst case" in bus_comment  # two cockpits on one bus


# ----------------------------------------------------------------- the codec refuses a broken DBC
@pytest.mark.parametrize(("old", "new", "match"), [
    ("SG_ Position : 16|16@1-", "SG_ Position : 23|16@0-", "little-endian"),
    ("SG_ Velocity :", "SG_ Speed :", "binding"),
    ('BA_ "E2EDataId" BO_ 272 4368;', "", "E2EDataId"),
    ("SG_ AliveCounter : 8|4@1+ (1,0) [0|14] \"\" Loader,Monitor\n SG_ Force",
     "SG_ AliveCounter : 8|3@1+ (1,0) [0|7] \"\" Loader,Monitor\n SG_ Force", "AliveCounter"),
    ("SG_ Mode : 14|2@1+ (1,0) [0|1]", "SG_ Mode : 14|2@1+ (1,0) [0|3]", "CommandMode"),
    ("BO_ 256 LoaderState_Pitch: 8 Loader", "BO_ 256 LoaderState_Pitch: 9 Loader", "8 bytes"),
], ids=["big-endian", "unbound-signal", "no-data-id", "short-counter", "enum-range", "bad-dlc"])
def test_codec_refuses_a_dbc_that_breaks_the_contract(tmp_path: Path, old: str, new: str,
                                                      match: str) -> None:
    text = DBC.read_text("utf-8")
    assert old in text
    broken = tmp_path / "broken.dbc"
    broken.write_text(text.replace(old, new, 1), "utf-8")
    with pytest.raises(CodecError, match=match):
        Codec(dbc_path=broken)


def test_codec_docstring_frame_table_matches_the_dbc() -> None:
    rows = re.findall(r"^\s{4}(\w+?)(?:_<Axis>)?\s+0x(\w+)\s+(\d)\s+(\d+) ms\s+(\w+)\s+(.+?)\s*$",
                      codec_module.__doc__ or "", flags=re.MULTILINE)
    assert len(rows) == len(PER_AXIS) + 2
    for kind, hex_id, dlc, cycle_ms, sender, streamed in rows:
        names = [f"{kind}_{a}" for a in AXES] if kind in PER_AXIS else [kind]
        for i, name in enumerate(names):
            msg = BY_NAME[name]
            assert msg.frame_id == int(hex_id.replace("a", str(i)), 16), name
            assert (msg.length, msg.cycle_time, msg.senders) == (int(dlc), int(cycle_ms), [sender])
            label = _enum_label(msg, "StreamedInMode").lower()
            assert streamed == ("any mode" if label == "any" else label), name


# ----------------------------------------------------------------- the frame-rate announcement
def test_feel_config_declares_the_frame_period_at_1_us() -> None:
    msg = BY_NAME["FeelConfig"]
    period = msg.get_signal_by_name("FramePeriod")
    assert (period.scale, period.unit, period.length) == (1e-6, "s", 24)
    # every built-in frame period is an exact number of microseconds
    for hz in (32, 64, 1000):
        assert round(1e6 / hz) * 1e-6 == pytest.approx(1 / hz, abs=1e-12)
    assert {s.name for s in msg.signals} == {"Crc", "AliveCounter", "FramePeriod", "Mode",
                                             "Pitch", "Roll", "Yaw", "StatePeriod", "Stopped"}
    values = {"Crc": 0, "AliveCounter": 0, "FramePeriod": 0.03125, "Mode": 0,
              "Pitch": 1, "Roll": 0, "Yaw": 0, "StatePeriod": 0.015625, "Stopped": 0}
    encoded = msg.encode(values)
    assert int.from_bytes(encoded, "little") >> 12 & 0xFFFFFF == 31250
    assert int.from_bytes(encoded, "little") >> 40 == 15625
    # the shutdown flag is the top bit, StatePeriod the 23 below it: 8.39 s at 1 us covers
    # every period a profile may have (max(T, S) <= 1 s, config.RANGES)
    stopped = int.from_bytes(msg.encode({**values, "Stopped": 1}), "little")
    assert (stopped >> 63, stopped >> 40 & 0x7FFFFF) == (1, 15625)
    state = msg.get_signal_by_name("StatePeriod")
    assert (state.start, state.length, state.maximum) == (40, 23, pytest.approx(8.388607))
    assert RANGES["period_s"].hi <= state.maximum and RANGES["loader.state_period_s"].hi <= 1


def test_feel_config_round_trips_through_the_codec() -> None:
    from loader_rt.messages import FeelConfig

    codec = Codec()
    sent = FeelConfig(0.015625, CommandMode.GRADIENT, True, False, True, 0.015625)
    arb_id, data = codec.encode(sent)
    assert (arb_id, len(data)) == (0x381, 8)
    assert Codec().decode(arb_id, data) == sent
    assert [a.label for a in sent.axes] == ["pitch", "yaw"]
    last = dataclasses.replace(sent, stopped=True)  # the shutdown announcement
    assert Codec().decode(*codec.encode(last)) == last and not sent.stopped
