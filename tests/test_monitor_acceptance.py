"""Issue 10's acceptance: the daemon's own logs of every built-in profile pass the
strict gates, and the same logs with injected defects report exactly those defects.

The logs come from ``loader-rt run --sim`` (simulated clock, so the periods are
exact); the defects are applied to the frames read back and written with
python-can's own BLF writer (channels, remote and error frames included).
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from monitor_report import one_channel

from loader_rt.cli import main
from loader_rt.codec import Codec
from loader_rt.config import frames_every, load_profile, profile_names
from loader_rt.monitor.analyzer import Frame
from loader_rt.monitor.sources import log_frames

STRICT = "late,missed,stopped,e2e"
DURATION_S = "2.5"  # > 1 s: every message, FeelConfig twice


def _profiles() -> list[str]:
    """The built-in profiles that speak the project DBC (what this monitor judges; an
    ODrive profile's traffic is CANSimple)."""
    return [n for n in profile_names() if load_profile(n).loader.protocol == "dbc"]


@pytest.fixture(scope="module")
def daemon_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("daemon-logs")
    logs = {}
    for name in [*_profiles(), "default"]:
        path = root / f"{name}.blf"
        argv = ["run", "--sim", "--duration", DURATION_S, "--log", str(path), "--json"]
        if name != "default":
            argv[2:2] = ["--profile", name]
        assert main(argv) == 0, name
        logs[name] = path
    return logs


def monitor(capsys: pytest.CaptureFixture[str], path: Path, *extra: str,
            gates: str = STRICT) -> tuple[int, dict]:  # type: ignore[type-arg]
    capsys.readouterr()
    code = main(["monitor", str(path), "--json", "--fail-on", gates, *extra])
    out = capsys.readouterr().out
    return code, json.loads(out)


def flags(report: dict) -> dict[str, int]:  # type: ignore[type-arg]
    """Every verdict that is not zero, per message (``Name@channel`` on several channels)."""
    out: dict[str, int] = {}
    channels = report["channels"]
    for ch_name, ch in channels.items():
        suffix = f"@{ch_name}" if len(channels) > 1 else ""
        for name, msg in ch["messages"].items():
            for key in ("late", "lost", "stopped", "e2e_errors", "out_of_order",
                        "unresolved_gaps"):
                if msg[key]:
                    out[f"{name}{suffix}.{key}"] = msg[key]
            if msg["missed_estimated"]:
                out[f"{name}{suffix}.missed_estimated"] = msg["missed_estimated"]
        for key in ("error_frames",):
            if ch[key]:
                out[f"{ch_name}.{key}"] = ch[key]
        if ch["remote_frames"]:
            out[f"{ch_name}.remote_frames"] = sum(ch["remote_frames"].values())
        if ch["absent"]:
            out[f"{ch_name}.absent"] = len(ch["absent"])
    return out


@pytest.mark.parametrize("name", [*_profiles(), "default"])
def test_daemon_log_passes_the_strict_gates(capsys: pytest.CaptureFixture[str],
                                            daemon_logs: dict[str, Path], name: str) -> None:
    code, report = monitor(capsys, daemon_logs[name], gates=STRICT + ",absent,errors")
    assert code == 0, flags(report)
    assert flags(report) == {}
    profile = load_profile("dms-pitch" if name == "default" else name)
    declared = one_channel(report)["declared"]
    assert declared["frame_period_ms"] == pytest.approx(profile.period_s * 1e3)
    codec = Codec()
    for msg_name, msg in one_channel(report)["messages"].items():
        if msg_name.startswith(("ForceCmd", "GradientCmd")):
            # judged against the rate the feel computer declares, not the DBC's cycle
            # (ForceCmd every frame; GradientCmd on change, refreshed every 20 ms or
            # every frame if T is longer)
            arb_id = next(m.frame_id for m in codec.messages() if m.name == msg_name)
            every = frames_every(codec.cycle_time_s(arb_id), profile.period_s)
            assert msg["expected_from"] == "declared"
            assert msg["expected_ms"] == pytest.approx(every * profile.period_s * 1e3)
            assert msg["period_ms"]["max"] == pytest.approx(every * profile.period_s * 1e3,
                                                            abs=2e-3)


# --------------------------------------------------------------------------- defects
def read(path: Path) -> list[Frame]:
    return list(log_frames(path))


def write(frames: list[Frame], path: Path) -> Path:
    with can.BLFWriter(str(path)) as writer:
        for f in frames:
            writer.on_message_received(can.Message(
                arbitration_id=f.arbitration_id, data=f.data, timestamp=f.timestamp_s,
                is_extended_id=f.is_extended_id, is_remote_frame=f.is_remote,
                is_error_frame=f.is_error, channel=int(f.channel or 0),
                dlc=f.dlc if f.dlc is not None else len(f.data)))
    return path


def ids_of(frames: list[Frame], arb_id: int) -> list[int]:
    return [i for i, f in enumerate(frames) if f.arbitration_id == arb_id and not f.is_remote]


LOG = "default"  # dms-pitch, T = 1/32 s, legacy force commands
FORCE, STATE = 0x120, 0x100


def delete_spread(frames: list[Frame]) -> list[Frame]:
    hits = ids_of(frames, FORCE)
    drop = {hits[10], hits[30], hits[50]}
    return [f for i, f in enumerate(frames) if i not in drop]


def cut_off(frames: list[Frame]) -> list[Frame]:
    t_mid = (frames[0].timestamp_s + frames[-1].timestamp_s) / 2
    return [f for f in frames if not (f.arbitration_id == FORCE and f.timestamp_s > t_mid)]


def flip_state(frames: list[Frame]) -> list[Frame]:
    out = list(frames)
    i = ids_of(frames, STATE)[200]
    data = bytearray(out[i].data)
    data[6] ^= 0x10
    out[i] = out[i]._replace(data=bytes(data))
    return out


def other_channel(frames: list[Frame]) -> str:
    # python-can's BLF writer numbers a named channel by its trailing digits
    return str(int(frames[0].channel) + 1)


def duplicate_channel(frames: list[Frame]) -> list[Frame]:
    copy = [f._replace(channel=other_channel(frames)) for f in frames]
    return sorted([*frames, *copy], key=lambda f: f.timestamp_s)


def add_rtr_and_errors(frames: list[Frame]) -> list[Frame]:
    t0 = frames[0].timestamp_s
    extra = [Frame(STATE, b"", t0 + 0.5003 + 0.1 * k, is_remote=True, channel=frames[0].channel,
                   dlc=8) for k in range(3)]
    extra += [Frame(0, b"", t0 + 0.7007 + 0.2 * k, is_error=True, channel=frames[0].channel)
              for k in range(2)]
    return sorted([*frames, *extra], key=lambda f: f.timestamp_s)


DEFECTS = [
    pytest.param(delete_spread, {"ForceCmd_Pitch.lost": 3}, id="frames-deleted"),
    pytest.param(cut_off, {"ForceCmd_Pitch.stopped": 1}, id="message-cut-off"),
    pytest.param(flip_state, {"LoaderState_Pitch.e2e_errors": 1}, id="bit-flipped"),
    pytest.param(duplicate_channel, {}, id="channel-duplicated"),
    pytest.param(add_rtr_and_errors, {"remote_frames": 3, "error_frames": 2},
                 id="rtr-and-error-frames"),
]


@pytest.mark.parametrize(("defect", "expected"), DEFECTS)
def test_injected_defects_are_reported_exactly(capsys: pytest.CaptureFixture[str],
                                               daemon_logs: dict[str, Path], tmp_path: Path,
                                               defect, expected: dict[str, int]) -> None:  # type: ignore[no-untyped-def]
    clean = read(daemon_logs[LOG])
    bad = write(defect(clean), tmp_path / "bad.blf")
    code, report = monitor(capsys, bad, gates=STRICT + ",errors")
    channel = clean[0].channel
    assert flags(report) == {(f"{channel}.{k}" if "." not in k else k): v
                             for k, v in expected.items()}
    assert code == (1 if expected else 0)  # RTR frames alone gate nothing; errors do


def test_cut_off_message_is_stopped_at_its_last_frame(capsys: pytest.CaptureFixture[str],
                                                      daemon_logs: dict[str, Path],
                                                      tmp_path: Path) -> None:
    clean = read(daemon_logs[LOG])
    frames = cut_off(clean)
    last = max(f.timestamp_s for f in frames if f.arbitration_id == FORCE)
    _, report = monitor(capsys, write(frames, tmp_path / "cut.blf"), gates="")
    stops = one_channel(report)["messages"]["ForceCmd_Pitch"]["stops"]
    assert stops == [{"stopped_s": pytest.approx(last, abs=1e-6), "resumed_s": None}]
    assert one_channel(report)["messages"]["ForceCmd_Pitch"]["stopped_now"] is True


def test_duplicated_channel_is_analysed_per_channel(capsys: pytest.CaptureFixture[str],
                                                    daemon_logs: dict[str, Path],
                                                    tmp_path: Path) -> None:
    clean = read(daemon_logs[LOG])
    _, single = monitor(capsys, daemon_logs[LOG], gates="")
    _, both = monitor(capsys, write(duplicate_channel(clean), tmp_path / "two.blf"), gates="")
    assert set(both["channels"]) == {clean[0].channel, other_channel(clean)}
    for ch in both["channels"].values():
        assert ch["bus_load_percent"] == pytest.approx(
            one_channel(single)["bus_load_percent"], rel=1e-6)
        assert ch["totals"]["e2e"] == 0
    code, one = monitor(capsys, write(duplicate_channel(clean), tmp_path / "two.blf"),
                        "-c", other_channel(clean))
    assert code == 0 and set(one["channels"]) == {other_channel(clean)}
    assert one_channel(one)["bus_load_percent"] == pytest.approx(
        one_channel(single)["bus_load_percent"], rel=1e-6)


def test_rtr_frames_cost_their_dlc_bits_but_no_e2e(capsys: pytest.CaptureFixture[str],
                                                   daemon_logs: dict[str, Path],
                                                   tmp_path: Path) -> None:
    clean = read(daemon_logs[LOG])
    _, base = monitor(capsys, daemon_logs[LOG], gates="")
    _, withrtr = monitor(capsys, write(add_rtr_and_errors(clean), tmp_path / "r.blf"),
                         gates="")
    assert one_channel(withrtr)["messages"]["LoaderState_Pitch"]["count"] == \
        one_channel(base)["messages"]["LoaderState_Pitch"]["count"]
    assert one_channel(withrtr)["remote_frames"] == {"0x100": 3}
    # a remote frame: 47 bits unstuffed whatever its DLC (no data field)
    extra_bits = (one_channel(withrtr)["bus_load_percent_unstuffed"] - one_channel(base)["bus_load_percent_unstuffed"]) \
        / 100 * 1e6 * base["all_channels"]["duration_s"]
    # (each load figure is reported to 1e-4 %: 1e-6 x 1 Mbit/s x 3 s = 3 bits a step, so
    # the difference of two is good to about 3 bits)
    assert extra_bits == pytest.approx(3 * 47, abs=3.0)
