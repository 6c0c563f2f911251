"""The monitor on clean synthetic logs in every format, and on logs with injected defects."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from monitor_report import one_channel
from test_monitor_busload import frame_stream, stuff_by_insertion
from test_monitor_traffic import clean_traffic, write_log

from loader_rt.codec import Codec
from loader_rt.messages import Axis, CommandMode, GradientCommand
from loader_rt.monitor.analyzer import Analyzer, Frame, MonitorSettings
from loader_rt.monitor.sources import log_frames

DURATION_S = 0.5


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    return clean_traffic(DURATION_S)


def independent_bits(frames: list[Frame]) -> tuple[int, int, int]:
    """(unstuffed, actual, worst) bits of the frames, from the test's own bit streams."""
    unstuffed = actual = worst = 0
    for f in frames:
        stream = frame_stream(f.arbitration_id, f.data)
        n = len(f.data)
        unstuffed += 47 + 8 * n
        actual += 47 + 8 * n + len(stuff_by_insertion(stream)) - len(stream)
        worst += 47 + 8 * n + (34 + 8 * n - 1) // 4
    return unstuffed, actual, worst


def check_clean(report: dict, frames: list[Frame], codec: Codec, *, exact_timestamps: bool) -> None:
    counts: dict[int, int] = {}
    for f in frames:
        counts[f.arbitration_id] = counts.get(f.arbitration_id, 0) + 1
    assert set(one_channel(report)["messages"]) == {codec.message_name(i) for i in counts}
    for arb_id, n in counts.items():
        msg = one_channel(report)["messages"][codec.message_name(arb_id)]
        cycle_ms = codec.cycle_time_s(arb_id) * 1e3
        assert msg["count"] == n
        assert msg["cycle_ms"] == pytest.approx(cycle_ms)
        assert msg["rate_hz"] == pytest.approx(1e3 / cycle_ms, rel=1e-6)
        tol = 1e-6 if exact_timestamps else 2e-3  # ms: HDR records integer microseconds
        for key in ("p50", "p99", "max", "min"):
            assert msg["period_ms"][key] == pytest.approx(cycle_ms, abs=tol), key
        assert (msg["late"], msg["missed"], msg["e2e_errors"], msg["stopped"]) == (0, 0, 0, 0)
        assert msg["lost"] == 0 and msg["missed_estimated"] is None  # the counter measures
    assert report["all_channels"]["totals"] == {"late": 0, "lost": 0, "missed_estimated": 0, "missed": 0,
                                "e2e": 0, "stopped": 0, "absent": 0, "errors": 0,
                                "remote": 0, "silent": 0, "truncated": 0}
    assert report["events"] == []
    duration = frames[-1].timestamp_s - frames[0].timestamp_s
    unstuffed, actual, worst = independent_bits(frames)
    rel = 1e-6 if exact_timestamps else 1e-4  # the report rounds to 1e-4 %
    assert report["all_channels"]["duration_s"] == pytest.approx(duration, rel=1e-6)
    assert one_channel(report)["bus_load_percent"] == pytest.approx(100 * actual / 1e6 / duration, rel=rel)
    assert one_channel(report)["bus_load_percent_worst"] == pytest.approx(100 * worst / 1e6 / duration, rel=rel)
    assert one_channel(report)["bus_load_percent_unstuffed"] == pytest.approx(
        100 * unstuffed / 1e6 / duration, rel=rel)
    # and the DBC's own budget (declared cycle times, gradient mode): within end effects
    assert one_channel(report)["bus_load_percent_unstuffed"] == pytest.approx(
        100 * codec.contract.bus_load(CommandMode.GRADIENT), rel=0.01)
    latency = one_channel(report)["loop_latency_ms"]
    grad_s = codec.cycle_time_s(codec.frame_id(GradientCommand, Axis.PITCH))
    for axis in ("pitch", "roll", "yaw"):
        # one latency per GradientCmd (on change with a 20 ms refresh: the generator
        # sends it at its DBC cycle time)
        assert latency[axis]["count"] == round(DURATION_S / grad_s)
        for key in ("p50", "p99", "max", "min"):
            assert latency[axis][key] == pytest.approx(0.3, abs=2e-3)
    feel = one_channel(report)["feel_timing"]
    assert feel["frames"] == DURATION_S * 100
    assert feel["overruns_during_monitor"] == feel["missed_during_monitor"] == 0
    # the generator's FeelTiming: wake 20..26 us, compute 120..130 us
    assert feel["wake_latency_ms"]["max"] == pytest.approx(0.026)
    assert feel["compute_ms"]["min"] == pytest.approx(0.120)


def test_in_process_feed_is_exact(frames: list[Frame]) -> None:
    codec = Codec()
    analyzer = Analyzer(codec)
    for f in frames:
        analyzer.feed(f.arbitration_id, f.data, f.timestamp_s)
    analyzer.finish()
    check_clean(analyzer.report(), frames, codec, exact_timestamps=True)
    # every bit accounted for, exactly as the independent bit streams say
    ch = analyzer.primary
    assert (ch.bits_unstuffed, ch.bits_actual, ch.bits_worst) == independent_bits(frames)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv"])
def test_clean_log_round_trip(frames: list[Frame], tmp_path: Path, suffix: str) -> None:
    path = write_log(frames, tmp_path / f"clean{suffix}")
    codec = Codec()
    analyzer = Analyzer(codec)
    n = analyzer.feed_all(log_frames(path))
    analyzer.finish()
    assert n == len(frames)
    check_clean(analyzer.report(), frames, codec, exact_timestamps=False)


# --------------------------------------------------------------------------- defects

def _index(frames: list[Frame], name: str, k: int, codec: Codec) -> int:
    arb_id = next(m.frame_id for m in codec.messages() if m.name == name)
    hits = [i for i, f in enumerate(frames) if f.arbitration_id == arb_id]
    return hits[k]


def delete(name: str, k: int, n: int = 1):  # type: ignore[no-untyped-def]
    def apply(frames: list[Frame], codec: Codec) -> list[Frame]:
        drop = {_index(frames, name, k + j, codec) for j in range(n)}
        return [f for i, f in enumerate(frames) if i not in drop]
    return apply


def shift(name: str, k: int, by_s: float):  # type: ignore[no-untyped-def]
    def apply(frames: list[Frame], codec: Codec) -> list[Frame]:
        i = _index(frames, name, k, codec)
        out = list(frames)
        out[i] = out[i]._replace(timestamp_s=out[i].timestamp_s + by_s)
        return sorted(out, key=lambda f: f.timestamp_s)
    return apply


def flip(name: str, k: int, byte: int, bit: int):  # type: ignore[no-untyped-def]
    def apply(frames: list[Frame], codec: Codec) -> list[Frame]:
        i = _index(frames, name, k, codec)
        out = list(frames)
        data = bytearray(out[i].data)
        data[byte] ^= 1 << bit
        out[i] = out[i]._replace(data=bytes(data))
        return out
    return apply


def duplicate(name: str, k: int, after_s: float):  # type: ignore[no-untyped-def]
    def apply(frames: list[Frame], codec: Codec) -> list[Frame]:
        i = _index(frames, name, k, codec)
        copy = frames[i]._replace(timestamp_s=frames[i].timestamp_s + after_s)
        return sorted([*frames, copy], key=lambda f: f.timestamp_s)
    return apply


DEFECTS = [
    # isolated loss: the counter says lost, the next frame is on time and usable
    pytest.param(delete("LoaderState_Pitch", 100), 0.5, "LoaderState_Pitch",
                 dict(lost=1), id="delete-one"),
    # 3 in a row: counter 4 ahead, beyond P01's MaxDeltaCounter 3: the daemon's checker
    # rejects the frame (sequence) as the monitor does; 4 silent cycles are a stop
    pytest.param(delete("GradientCmd_Roll", 10, 3), 0.5, "GradientCmd_Roll",
                 dict(lost=3, stopped=1, rejected={"sequence": 1}), id="delete-three"),
    # 15 lost frames wrap the P01 counter exactly: the counter cannot count them; the
    # silence is a stop and the first frame after it is late
    pytest.param(delete("LoaderState_Yaw", 50, 15), 0.5, "LoaderState_Yaw",
                 dict(late=1, stopped=1, unresolved_gaps=1), id="delete-fifteen-counter-blind"),
    pytest.param(shift("GradientCentre_Roll", 20, 0.003), 0.2, "GradientCentre_Roll",
                 dict(late=1), id="shift-late-3ms"),
    pytest.param(shift("FeelTiming", 30, -0.004), 0.2, "FeelTiming",
                 dict(late=1), id="shift-early-4ms"),  # the period after it is 14 ms
    # a corrupt frame arrived: an E2E error, not a lost frame
    pytest.param(flip("GradientCmd_Yaw", 7, 5, 3), 0.5, "GradientCmd_Yaw",
                 dict(rejected={"crc": 1}), id="bitflip-payload"),
    pytest.param(flip("LoaderState_Roll", 300, 1, 0), 0.5, "LoaderState_Roll",
                 dict(rejected={"crc": 1}), id="bitflip-counter"),
    pytest.param(duplicate("GradientCentre_Pitch", 10, 0.005), 0.5, "GradientCentre_Pitch",
                 dict(rejected={"repeated": 1}, count=1), id="counter-repeat"),
]

FLAGS = ("late", "lost", "stopped", "unresolved_gaps")


@pytest.mark.parametrize(("defect", "tolerance", "target", "expected"), DEFECTS)
def test_injected_defect_found_exactly(frames: list[Frame], defect, tolerance: float,  # type: ignore[no-untyped-def]
                                       target: str, expected: dict) -> None:
    codec = Codec()
    bad = defect(frames, codec)
    clean = Analyzer(codec, MonitorSettings(late_tolerance=tolerance))
    clean.feed_all(frames)
    analyzer = Analyzer(Codec(), MonitorSettings(late_tolerance=tolerance))
    analyzer.feed_all(bad)
    analyzer.finish()
    report = analyzer.report()
    for name, msg in one_channel(report)["messages"].items():
        want = expected if name == target else {}
        for flag in FLAGS:
            assert msg[flag] == want.get(flag, 0), f"{name}.{flag}"
        assert msg["rejected"] == want.get("rejected", {}), name
        assert msg["e2e_errors"] == sum(want.get("rejected", {}).values()), name
        base = clean.message(name).count
        change = len(bad) - len(frames) if name == target else 0
        assert msg["count"] == base + change, name
    totals = report["all_channels"]["totals"]
    assert totals["late"] == expected.get("late", 0)
    assert totals["missed"] == totals["lost"] == expected.get("lost", 0)
    assert totals["stopped"] == expected.get("stopped", 0)
    kinds = {e["kind"] for e in report["events"]}
    assert all(e["message"] == target for e in report["events"])
    assert ("late" in kinds) == bool(expected.get("late"))
    assert ("stopped" in kinds) == ("resumed" in kinds) == bool(expected.get("stopped"))
    if expected.get("late"):
        t_late = one_channel(report)["messages"][target]["late_times_s"]
        assert len(t_late) == 1 and frames[0].timestamp_s < t_late[0] < frames[-1].timestamp_s


def test_defects_survive_a_log_file(frames: list[Frame], tmp_path: Path) -> None:
    codec = Codec()
    bad = delete("LoaderState_Pitch", 100)(frames, codec)
    bad = flip("GradientCmd_Yaw", 7, 5, 3)(bad, codec)
    path = write_log(bad, tmp_path / "bad.blf")
    analyzer = Analyzer(Codec())
    analyzer.feed_all(log_frames(path))
    analyzer.finish()
    totals = analyzer.totals()
    assert (totals["late"], totals["lost"], totals["e2e"], totals["stopped"]) == (0, 1, 1, 0)
    assert analyzer.message("LoaderState_Pitch").lost == 1
    assert analyzer.message("GradientCmd_Yaw").rejects["crc"] == 1


def test_settings_are_validated() -> None:
    from loader_rt.errors import ConfigError

    with pytest.raises(ConfigError, match="late tolerance"):
        MonitorSettings(late_tolerance=-0.1)
    with pytest.raises(ConfigError, match="bitrate"):
        dataclasses.replace(MonitorSettings(), bitrate=0)


def test_feel_timing_counters_are_unwrapped() -> None:
    from loader_rt.messages import FeelTiming

    sender = Codec()
    analyzer = Analyzer(Codec())
    overruns = [61, 62, 63, 0, 1, 1]  # cumulative modulo 64: 4 overruns while monitored
    missed = [5, 5, 6, 6, 6, 9]       # 4 missed
    for k, (o, m) in enumerate(zip(overruns, missed, strict=True)):
        arb_id, data = sender.encode(FeelTiming(10 * k, 30 + k, 200 + 100 * k, o, m))
        analyzer.feed(arb_id, data, 5.0 + 0.01 * k)
    feel = one_channel(analyzer.report())["feel_timing"]
    assert feel["frames"] == 6
    assert (feel["overruns_during_monitor"], feel["missed_during_monitor"]) == (4, 4)
    assert (feel["overruns"], feel["missed"], feel["frame_counter"]) == (1, 9, 50)
    assert feel["compute_ms"]["max"] == pytest.approx(0.7)
    assert feel["wake_latency_ms"]["min"] == pytest.approx(0.030)
