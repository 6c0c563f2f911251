"""Expected periods, loss, late, stopped and absent on small hand-made streams
(real frames from the codec, exact timestamps), each verdict from first principles."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from monitor_report import one_channel

from loader_rt.codec import Codec, Contract
from loader_rt.messages import (
    Axis,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelConfig,
    ForceCommand,
    GradientCommand,
    LoaderState,
)
from loader_rt.monitor.analyzer import Analyzer, MonitorSettings

T = 1 / 32


def _config(mode: CommandMode = CommandMode.LEGACY) -> FeelConfig:
    return FeelConfig(T, mode, True, False, False, T)


def feed(analyzer: Analyzer, codec: Codec, msg: object, t: float) -> str:
    arb_id, data = codec.encode(msg)  # type: ignore[arg-type]
    return analyzer.feed(arb_id, data, t).kind


def test_declared_rate_judges_frames_seen_before_the_declaration() -> None:
    codec, analyzer = Codec(), Analyzer()
    for k in range(40):  # 32 Hz force commands; FeelConfig only after 0.5 s
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), k * T)
        if k == 16:
            feed(analyzer, codec, _config(), k * T + 1e-4)
    analyzer.finish()
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert (msg["expected_ms"], msg["expected_from"]) == (31.25, "declared")
    assert (msg["late"], msg["lost"], msg["stopped"]) == (0, 0, 0)


def test_without_a_declaration_the_dbc_is_the_fallback() -> None:
    codec, analyzer = Codec(), Analyzer()
    for k in range(60):
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), k * T)
    analyzer.finish()
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert (msg["expected_ms"], msg["expected_from"]) == (1.0, "dbc")
    # every 31.25 ms gap is 30 cycles late and a stop; the counter says nothing lost
    assert msg["late"] == 59 and msg["lost"] == 0


def test_cycle_override_wins() -> None:
    codec = Codec()
    analyzer = Analyzer(settings=MonitorSettings(cycle_overrides=(("ForceCmd_Pitch", 0.02),)))
    feed(analyzer, codec, _config(), 0.0)
    for k in range(10):
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), k * 0.02)
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert (msg["expected_ms"], msg["expected_from"], msg["late"]) == (20.0, "override", 0)


def test_burst_after_a_delay_is_late_not_lost() -> None:
    codec, analyzer = Codec(), Analyzer()
    feed(analyzer, codec, _config(), 0.0)
    times = [k * T for k in range(10)]
    times[5:8] = [7 * T + 1e-3, 7 * T + 2e-3, 7 * T + 3e-3]  # 5 and 6 held back, then a burst
    for t in times:
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), t)
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert (msg["late"], msg["lost"]) == (1, 0)


def test_loss_is_counted_from_the_counter_and_is_not_late() -> None:
    codec, analyzer = Codec(), Analyzer()
    feed(analyzer, codec, _config(), 0.0)
    for k in range(20):
        arb_id, data = codec.encode(ForceCommand(Axis.PITCH, 1.0))
        if k not in (5, 12, 13):
            analyzer.feed(arb_id, data, k * T)
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert (msg["lost"], msg["lost_events"], msg["late"], msg["stopped"]) == (3, 2, 0, 0)
    assert msg["missed"] == 3 and msg["missed_estimated"] is None


def test_stop_to_the_end_and_live_to_now_then_resume() -> None:
    codec, analyzer = Codec(), Analyzer()
    feed(analyzer, codec, _config(), 0.0)
    for k in range(10):
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), k * T)
    last = 9 * T
    analyzer.check_timeouts(last + 3.4 * T)  # within 3 + 0.5 cycles: not yet
    assert analyzer.totals()["stopped"] == 0
    analyzer.check_timeouts(last + 3.6 * T)
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert msg["stopped"] == 1 and msg["stopped_now"]
    assert msg["stops"] == [{"stopped_s": pytest.approx(last), "resumed_s": None}]
    feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), 1.0)
    msg = one_channel(analyzer.report())["messages"]["ForceCmd_Pitch"]
    assert msg["stops"] == [{"stopped_s": pytest.approx(last), "resumed_s": 1.0}]
    assert msg["stopped"] == 1 and not msg["stopped_now"]
    assert [e["kind"] for e in analyzer.report()["events"]][-3:-1] == ["stopped", "resumed"]


def test_disengaged_axis_and_mode_switch_are_not_stops() -> None:
    codec, analyzer = Codec(), Analyzer()
    feed(analyzer, codec, _config(), 0.0)
    k = 0
    for k in range(20):  # legacy, then a switch to gradient: ForceCmd ends, GradientCmd starts
        feed(analyzer, codec, ForceCommand(Axis.PITCH, 1.0), k * T)
        feed(analyzer, codec, ControlCommand(Axis.PITCH, ControlRequest.NONE,
                                             CommandMode.LEGACY), k * T + 1e-4)
    for k in range(20, 40):
        feed(analyzer, codec, GradientCommand(Axis.PITCH, 1000.0, 10.0, 0.0), k * T)
        feed(analyzer, codec, ControlCommand(Axis.PITCH, ControlRequest.NONE,
                                             CommandMode.GRADIENT), k * T + 1e-4)
    # then the feel computer disengages: its command stream ends on purpose
    feed(analyzer, codec, ControlCommand(Axis.PITCH, ControlRequest.DISENGAGE,
                                         CommandMode.GRADIENT), 40 * T)
    for j in range(41, 80):  # the loader keeps reporting
        feed(analyzer, codec, LoaderState(Axis.PITCH, 0.0, 0.0, 0.0, False, CommandMode.GRADIENT,
                                          False, False), j * T)
    analyzer.finish()
    totals = analyzer.totals()
    assert totals["stopped"] == 0, analyzer.report()["events"]


def test_silent_run_and_absent_messages() -> None:
    analyzer = Analyzer()
    analyzer.finish()
    assert analyzer.gated(["stopped", "absent", "late"]) == ["stopped", "absent"]
    codec, analyzer = Codec(), Analyzer()
    feed(analyzer, codec, _config(), 0.0)
    for k in range(80):  # 2.5 s of state only: the declared commands never came
        feed(analyzer, codec, LoaderState(Axis.PITCH, 0.0, 0.0, 0.0, False, CommandMode.LEGACY,
                                          False, False), k * T)
    analyzer.finish()
    absent = analyzer.absent()
    assert "ForceCmd_Pitch" in absent and "Control_Pitch" in absent
    assert "GradientCmd_Pitch" not in absent  # not the declared mode
    assert "ForceCmd_Roll" not in absent  # not a declared axis
    assert analyzer.gated(["absent", "stopped"]) == ["absent"]


def test_without_a_counter_missed_is_an_estimate(tmp_path: Path) -> None:
    """A DBC whose Control frames carry no E2E: loss can only be estimated from gaps."""
    text = (Path(__file__).parents[1] / "dbc" / "control_loader.dbc").read_text("utf-8")
    block = re.search(r"BO_ 768 Control_Pitch: 2 FeelComputer\n(.*?)\n\n", text, re.S)
    assert block is not None
    body = "\n".join(line for line in block.group(1).splitlines()
                     if "Crc" not in line and "AliveCounter" not in line)
    text = text.replace(block.group(0), block.group(0).replace(block.group(1), body), 1)
    text = text.replace('BA_ "E2EProfile" BO_ 768 1;\n', "")
    dbc = tmp_path / "no-e2e.dbc"
    dbc.write_text(text, "utf-8")
    codec = Codec(dbc_path=dbc)
    analyzer = Analyzer(Contract(dbc), MonitorSettings(use_declared=False))
    for k in [0, 1, 2, 5, 6]:  # cycle 20 ms; 3 and 4 missing
        feed(analyzer, codec, ControlCommand(Axis.PITCH, ControlRequest.NONE,
                                             CommandMode.LEGACY), k * 0.02)
    msg = one_channel(analyzer.report())["messages"]["Control_Pitch"]
    assert (msg["lost"], msg["missed_estimated"], msg["missed"]) == (None, 2, 2)
    assert msg["loss_from"] == "estimated from gaps" and msg["late"] == 1


def _forged(codec: Codec, msg: FeelConfig, *, counter: int, crc_ok: bool = True) -> tuple[
        int, bytes]:
    from loader_rt.testing.faults import with_raw
    arb_id, data = codec.encode(msg)
    data = with_raw(codec, arb_id, data, {}, counter=counter)
    if not crc_ok:
        data = bytes([data[0] ^ 0xFF]) + data[1:]
    return arb_id, data


def test_a_forged_or_corrupt_feelconfig_does_not_set_the_periods() -> None:
    """Issue 18: the periods every verdict is judged by come from the sender's trusted
    word. A corrupt FeelConfig, a second sender's (same counter, other content) and a
    forged one with the next counter (once) do not change them; the genuine sender
    repeating a new declaration does."""
    genuine, forger, analyzer = Codec(), Codec(), Analyzer()
    feed(analyzer, genuine, _config(), 0.0)
    slow = FeelConfig(4 * T, CommandMode.LEGACY, True, False, False, 4 * T)
    # corrupt (bad CRC) and a second sender on the counter just used: rejected
    arb_id, data = _forged(forger, slow, counter=1, crc_ok=False)
    assert analyzer.feed(arb_id, data, 0.1).kind == "crc"
    arb_id, data = _forged(forger, slow, counter=0)
    assert analyzer.feed(arb_id, data, 0.2).kind == "conflict"
    # the next counter: E2E passes, but one frame does not change the declaration
    arb_id, data = _forged(forger, slow, counter=1)
    assert analyzer.feed(arb_id, data, 0.3).kind in ("ok", "syncing")
    for k in range(40):
        feed(analyzer, genuine, ForceCommand(Axis.PITCH, 1.0), 0.5 + k * T)
    analyzer.finish()
    report = one_channel(analyzer.report())
    assert report["declared"]["frame_period_ms"] == pytest.approx(T * 1e3)
    assert report["messages"]["ForceCmd_Pitch"]["late"] == 0
    # a restarted feel computer declaring a new rate twice in a row is believed
    restarted = Analyzer()
    codec = Codec()
    feed(restarted, codec, _config(), 0.0)
    feed(restarted, codec, slow, 1.0)
    assert one_channel(restarted.report())["declared"]["frame_period_ms"] == pytest.approx(T * 1e3)
    feed(restarted, codec, slow, 2.0)
    assert one_channel(restarted.report())["declared"]["frame_period_ms"] == pytest.approx(4 * T * 1e3)
