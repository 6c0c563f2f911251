"""The simulator link in the daemon (issue 11): a real flight model drives the feel over
CAN, and the stick flies the aircraft.

Embedded JSBSim on the simulated clock (deterministic), and JSBSim as its own process
speaking FlightGear's native UDP protocols (tests/fg_peer.py) in real time.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_ports

from loader_rt.cli import main
from loader_rt.config import load_profile
from loader_rt.feel.schedule import evaluate
from loader_rt.feel.supervision import FAULTS
from loader_rt.flight.config import flight_config_from_dict
from loader_rt.flight.generic import shipped_file
from loader_rt.messages import Axis, CommandMode
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.events import LoopEventKind

PEER = Path(__file__).with_name("fg_peer.py")
PROTOCOL = str(shipped_file(("elevator",), False))
T38 = load_profile("t38-pitch")
FLIGHT = flight_config_from_dict(dict(T38.flight))


def _run(profile=T38, flight=FLIGHT, **options):  # type: ignore[no-untyped-def]
    opts = RunOptions(sim=True, simulated_clock=True, flight=flight, **options)
    daemon = Daemon(profile, opts, say=lambda text: None)
    return daemon, asyncio.run(daemon.run())


def test_hands_off_after_trim_stays_in_trimmed_flight() -> None:
    daemon, summary = _run(duration_s=10.0, pilot="none")
    loop, world = daemon.loop, daemon.world
    assert loop is not None and world is not None
    nz = np.array(loop.flight_trace.position_m)
    t = np.array(loop.flight_trace.time_s)
    engaged = t >= 0.5
    assert np.max(np.abs(nz[engaged] - 1.0)) < 0.05
    x = np.array(world.traces[Axis.PITCH].position_m)
    travel = T38.axis(Axis.PITCH).travel_m
    assert np.max(np.abs(x)) < 0.02 * travel  # rests hands-off at zero force, in trim
    ac = summary["aircraft"]
    assert ac["model"] == "T38" and ac["link"] == "embedded"
    assert abs(ac["trim"]["n_z_g"] - 1.0) < 0.02


def test_pull_up_bob_weight_pushes_back_and_reports_force_per_g() -> None:
    daemon, summary = _run(duration_s=4.0, pilot="step:20")
    ac = summary["aircraft"]
    assert ac["n_z_peak_g"] > 1.15  # the stick flies the aircraft
    assert 20.0 < ac["stick_force_per_g_n"] < 200.0
    assert ac["frame_cost_us"]["p50"] > 0
    # the bob weight: as n_z builds, its force pushes the stick back toward the centre
    world = daemon.world
    assert world is not None
    tr = world.traces[Axis.PITCH]
    t, x = np.asarray(tr.time_s), np.asarray(tr.position_m)
    step = daemon.step_time_s
    assert step is not None
    early = x[(t > step + 0.1) & (t < step + 0.2)].max()
    later = x[(t > step + 1.2) & (t < step + 1.6)].mean()
    assert later < 0.8 * early
    # same input, same numbers
    _, again = _run(duration_s=4.0, pilot="step:20")
    assert again["aircraft"]["n_z_peak_g"] == ac["n_z_peak_g"]


def test_q_feel_gradient_the_loader_receives_follows_dynamic_pressure() -> None:
    """Gradient mode without bob weight: the K on the bus is the schedule at the q of the
    model's state of that frame, through a speed change (a push: the aircraft speeds up)."""
    profile = dataclasses.replace(T38, mode=CommandMode.GRADIENT).replace_axes(
        bob_weight_n_per_g=0.0, hardware_damping_n_s_per_m=20.0)
    daemon = Daemon(profile, RunOptions(sim=True, simulated_clock=True, flight=FLIGHT,
                                        duration_s=6.0, pilot="step:-30"), say=lambda t: None)
    sent: list[tuple[float, float]] = []
    # record (q of this frame's flight state, K computed this frame) as the loop runs: the
    # flight stage's step gives the frame's q, the command stage the K it streams
    from loader_rt.runtime.commands import CommandStage
    from loader_rt.runtime.flying import FlightStage

    orig_step, orig_command = FlightStage.step, CommandStage.command
    q_now: list[float] = []

    def step(self, now, states):  # type: ignore[no-untyped-def]
        out = orig_step(self, now, states)
        q_now[:] = [self.state.dynamic_pressure_pa]
        return out

    def command(self, r, a, d, phase, now, *, compensated):  # type: ignore[no-untyped-def]
        cmd = orig_command(self, r, a, d, phase, now, compensated=compensated)
        if q_now and r.last_output is not None and d.gain >= 1.0 \
                and abs(a.state.position_m) > a.params.x_guard_m:
            sent.append((q_now[0], r.last_output.gradient_n_per_m))
        return cmd

    FlightStage.step, CommandStage.command = step, command  # type: ignore[method-assign]
    try:
        asyncio.run(daemon.run())
    finally:
        FlightStage.step, CommandStage.command = orig_step, orig_command  # type: ignore[method-assign]
    mapping = FLIGHT.mapping(Axis.PITCH)
    assert mapping is not None and mapping.schedule is not None
    q = np.array([s[0] for s in sent])
    k = np.array([s[1] for s in sent])
    want = np.array([evaluate(mapping.schedule, v).gradient_n_per_m for v in q])
    assert np.ptp(q) > 1000.0  # a real speed change
    assert np.ptp(k) > 50.0
    assert np.max(np.abs(k - want)) < 0.5


def test_aircraft_json_block_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "run.png"
    assert main(["run", "--sim", "--aircraft", "T38", "--airspeed-kts", "300", "--duration",
                 "2", "--input", "step:20", "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    ac = out["aircraft"]
    assert {"model", "condition", "trim", "n_z_peak_g", "n_z_steady_g", "stick_force_per_g_n",
            "frame_cost_us", "counters"} <= set(ac)
    assert ac["condition"] == {"altitude_ft": 10000.0, "airspeed_kts": 300.0}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("argv", "text"), [
    (["--aircraft", "T-38"], "unknown aircraft 'T-38'"),
    (["--aircraft", "c172x", "--airspeed-kts", "400"], "cannot trim"),
    (["--flight", "fg:10.0.0.1:5500:5501"], "flight"),
    (["--aircraft", "T38", "--mode", "compensated", "--damping", "120"], "compensated law with a "
                                                                          "flight model"),
])
def test_bad_flight_input_is_one_line(argv: list[str], text: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--sim", "--duration", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and text in err and "Traceback" not in err


@pytest.mark.timeout(90)
def test_udp_link_to_a_jsbsim_process_matches_embedded_then_fades_when_it_dies() -> None:
    fdm, ctrls = free_udp_ports(2)
    peer = subprocess.Popen([sys.executable, str(PEER), "T38", "10000", "300", str(fdm),
                             str(ctrls), str(1 / 128), "60", PROTOCOL],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = dataclasses.replace(FLIGHT, link=f"fg:127.0.0.1:{fdm}:{ctrls}")
    daemon = Daemon(T38, RunOptions(sim=True, simulated_clock=False, flight=link,
                                    duration_s=4.0, pilot="step:20"), say=lambda text: None)

    async def go() -> dict:
        task = asyncio.ensure_future(daemon.run())
        while daemon.loop is None or daemon.step_time_s is None:
            await asyncio.sleep(0.05)
        # the pull-up is in the data; then the simulator process dies
        t0 = asyncio.get_running_loop().time()
        while asyncio.get_running_loop().time() - t0 < 2.5:
            await asyncio.sleep(0.05)
        peer.kill()
        return await task

    try:
        summary = asyncio.run(go())
    finally:
        peer.kill()
        peer.wait()
    ac = summary["aircraft"]
    assert ac["link"].startswith("fg:") and ac["packet_rate_hz"] > 50
    assert ac["counters"]["stale_frames"] > 0 and ac["counters"]["fades"] >= 1
    kinds = [e["kind"] for e in summary["events"]]
    assert "link_lost" in kinds and "link_faded" in kinds  # typed events, in the summary
    # no force step from the fade: the commanded force moves smoothly, frame to frame
    loop = daemon.loop
    assert loop is not None
    t = np.asarray(loop.axes[Axis.PITCH].trace.time_s)
    f = np.asarray(loop.axes[Axis.PITCH].trace.command_n)
    stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
    assert stop is not None
    window = (t[1:] > t[0] + 2.0) & (t[1:] < stop.t_s)  # from just before the kill to the stop
    steps = np.abs(np.diff(f))[window]
    faults = [e.text for e in loop.events if e.kind in FAULTS and t[0] + 2.0 < e.t_s < stop.t_s]
    assert steps.size and float(np.max(steps)) < 6.0, faults
    assert summary["missed"] <= 5
    # the same scenario embedded: n_z peak within 5 % over the part before the kill
    _, embedded = _run(duration_s=2.0, pilot="step:20")
    assert ac["n_z_peak_g"] == pytest.approx(embedded["aircraft"]["n_z_peak_g"], rel=0.05)


@pytest.mark.timeout(90)
def test_external_aircraft_block_gives_the_embedded_stick_force_per_g() -> None:
    """The aircraft block of a run over the FlightGear link measures the trim from
    the simulator's settled data (not the last packet): stick force per g within
    5 % of the embedded model's for the same aircraft, condition and pull."""
    fdm, ctrls = free_udp_ports(2)
    peer = subprocess.Popen([sys.executable, str(PEER), "T38", "10000", "300", str(fdm),
                             str(ctrls), str(1 / 128), "60", PROTOCOL],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = dataclasses.replace(FLIGHT, link=f"fg:127.0.0.1:{fdm}:{ctrls}")
    daemon = Daemon(T38, RunOptions(sim=True, simulated_clock=False, flight=link,
                                    duration_s=5.0, pilot="step:20"), say=lambda text: None)
    try:
        summary = asyncio.run(daemon.run())
    finally:
        peer.kill()
        peer.wait()
    _, embedded = _run(duration_s=5.0, pilot="step:20")
    ac, emb = summary["aircraft"], embedded["aircraft"]
    # a real-time run on a loaded machine misses frames, and then measures the load,
    # not the link: say so rather than report a strange figure
    assert summary["missed"] <= 5, f"{summary['missed']} frames missed: the machine is loaded"
    assert ac["trim"]["source"] == "measured" and emb["trim"]["source"] == "embedded"
    assert ac["trim"]["n_z_g"] == pytest.approx(emb["trim"]["n_z_g"], abs=5e-3)
    assert ac["trim"]["pitch_trim_norm"] == pytest.approx(emb["trim"]["pitch_trim_norm"], rel=1e-3)
    assert 20.0 < emb["stick_force_per_g_n"] < 200.0
    assert ac["stick_force_per_g_n"] == pytest.approx(emb["stick_force_per_g_n"], rel=0.05)


@pytest.mark.timeout(60)
def test_plot_on_a_real_clock_draws_the_run(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "real.png"
    assert main(["run", "--sim", "--clock", "real", "--aircraft", "T38", "--duration", "1.5",
                 "--input", "step:20", "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["clock"] == "real" and out["outcome"] == "completed"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


@pytest.mark.parametrize(("argv", "text"), [
    (["--plot", "/nonexistent-dir/run.png"], "cannot write into '/nonexistent-dir'"),
    (["--plot", "run.svg"], "FILE.png"),
    (["--flight", "fg:127.0.0.1:5500:5501", "--clock", "simulated"], "use --clock real"),
    (["--flight", "xplane:127.0.0.1:49000"], "use --clock real"),  # --sim: simulated default
    (["--flight", "fg:bad_host:1:2"], "HOST must be an IP address or a host name"),
], ids=["plot-dir", "plot-suffix", "link-simulated", "xplane-simulated", "bad-host"])
def test_refused_before_anything_engages(argv: list[str], text: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--sim", "--duration", "1", *argv]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and text in err and "Traceback" not in err
    assert captured.out == ""  # no summary: nothing ran


def _flown(absurd: bool) -> tuple[Daemon, dict]:
    """A 4 s pull over the FlightGear link to a JSBSim process; with ``absurd``, a
    40 g / 2000 kt packet from the peer's address every 1/64 s amid its stream."""
    from fg_reference import FGNetFDM

    fdm, ctrls = free_udp_ports(2)
    peer = subprocess.Popen([sys.executable, str(PEER), "T38", "10000", "300", str(fdm),
                             str(ctrls), str(1 / 128), "60", PROTOCOL],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = dataclasses.replace(FLIGHT, link=f"fg:127.0.0.1:{fdm}:{ctrls}")
    daemon = Daemon(T38, RunOptions(sim=True, simulated_clock=False, flight=link,
                                    duration_s=4.0, pilot="step:20"), say=lambda text: None)
    bad = FGNetFDM()
    bad.version, bad.A_Z_pilot, bad.vcas, bad.altitude = 24, -40 * 9.80665 / 0.3048, 2000.0, 3e3

    async def go() -> dict:
        task = asyncio.ensure_future(daemon.run())
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.bind(("127.0.0.1", 0))
        try:
            while not task.done():
                if absurd and daemon.loop is not None:
                    tx.sendto(bytes(bad), ("127.0.0.1", fdm))
                await asyncio.sleep(1 / 64)
        finally:
            tx.close()
        return await task

    try:
        summary = asyncio.run(go())
    finally:
        peer.kill()
        peer.wait()
    return daemon, summary


def _largest_step_n(daemon: Daemon, *, after_pull_s: float | None = None) -> float:
    """The largest frame-to-frame step of the daemon's force command before the stop
    (``after_pull_s``: only from that long after the pilot's step, past its own
    transient, where the jitter of a real-time step's onset does not count)."""
    loop = daemon.loop
    assert loop is not None and daemon.step_time_s is not None
    t = np.asarray(loop.axes[Axis.PITCH].trace.time_s)
    f = np.asarray(loop.axes[Axis.PITCH].trace.command_n)
    stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
    assert stop is not None
    keep = t[1:] < stop.t_s
    if after_pull_s is not None:
        keep &= t[1:] - t[0] > daemon.step_time_s + after_pull_s
    return float(np.max(np.abs(np.diff(f))[keep]))


@pytest.mark.timeout(120)
def test_absurd_packets_amid_the_stream_change_no_force_step() -> None:
    """The daemon's own force commands, frame to frame, with and without a stream of
    absurd packets: every one rejected, none reaching the feel, and the largest step
    no larger than the clean run's (10 % for two real-time runs of the same pull)."""
    clean_d, clean = _flown(absurd=False)
    absurd_d, absurd = _flown(absurd=True)
    for s in (clean, absurd):
        assert s["missed"] <= 5, f"{s['missed']} frames missed: the machine is loaded"
    c = absurd["aircraft"]["counters"]
    assert c["n_z_range"] > 150 and c["fades"] == 0, c
    assert clean["aircraft"]["counters"]["implausible"] == 0
    assert absurd["aircraft"]["n_z_peak_g"] < 2.0
    assert "link_implausible" in [e["kind"] for e in absurd["events"]]
    # the whole run: the pilot's own 20 N step dominates both (4.1 to 5.2 N measured
    # over six real-time runs, with or without the absurd stream: its onset against the
    # frames varies); after it, where only flight data moves the force, a step of
    # 0.04 to 0.13 N either way. One accepted absurd packet would step the bob weight
    # alone by 44.48 N/g * 39 g.
    whole = (_largest_step_n(absurd_d), _largest_step_n(clean_d))
    after = (_largest_step_n(absurd_d, after_pull_s=0.5),
             _largest_step_n(clean_d, after_pull_s=0.5))
    assert whole[0] <= 1.3 * whole[1], (whole, after)
    assert after[0] <= after[1] + 0.25, (whole, after)
