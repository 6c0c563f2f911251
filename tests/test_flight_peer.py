"""The FlightGear link against a real JSBSim process as the FlightGear-format peer
(tests/fg_peer.py, which applies our controls by the shipped generic protocol
file): the embedded model's n_z peak within 5 %, a smooth fade when the peer is
killed, its trim followed across a restart at another speed (hands-off
trimmed), and an interleaved stream of absurd packets rejected with no larger
force step than the clean run. In-process: the link and what the loop would
render from it (q-feel spring and bob weight, faded by the link)."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_ports
from fg_reference import FGNetFDM, flightgear_properties

from loader_rt.feel.schedule import make_schedule
from loader_rt.flight.bobweight import initial_bob_state
from loader_rt.flight.config import BobWeightMode, FlightConfig
from loader_rt.flight.feel_input import StaticFeel, flight_feel
from loader_rt.flight.generic import shipped_file
from loader_rt.flight.jsbsim_model import JSBSimModel
from loader_rt.flight.model import ControlInput, Controls, FlightState
from loader_rt.flight.udp import UdpFlightModel
from loader_rt.messages import Axis

PEER = Path(__file__).with_name("fg_peer.py")
PROTOCOL = str(shipped_file(("elevator",), False))
G_FT = 9.80665 / 0.3048
T_FRAME = 1 / 64
STEP_X_M = 0.01
SCHEDULE = make_schedule("dynamic_pressure_pa", (10_000.0, 15_000.0), (1_400.0, 2_000.0))
STATIC = StaticFeel(gradient_n_per_m=1751.26, bob_weight_n_per_g=44.48)


def start_peer(ports: list[int], kts: float, dump: Path | None = None) -> subprocess.Popen[bytes]:
    args = [sys.executable, str(PEER), "T38", "10000", str(kts), str(ports[0]), str(ports[1]),
            str(1 / 128), "60", PROTOCOL]
    if dump is not None:
        args.append(str(dump))
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def stop(peer: subprocess.Popen[bytes]) -> None:
    peer.kill()
    peer.wait()


def controls(x_m: float, t: float) -> Controls:
    return Controls(t, {Axis.PITCH: ControlInput(x_m)})


class Rendered:
    """What the loop would render from the link's states, frame by frame."""

    def __init__(self) -> None:
        self.states: list[FlightState] = []
        self.forces: list[float] = []
        self.memory = initial_bob_state(1.0)

    def add(self, s: FlightState, x_m: float) -> None:
        self.memory, feel = flight_feel(STATIC, SCHEDULE, s, self.memory,
                                        mode=BobWeightMode.MANOEUVRE, period_s=T_FRAME)
        self.states.append(s)
        self.forces.append(feel.gradient_n_per_m * x_m + feel.bob_n)

    def max_step(self, start: int = 0) -> float:
        return float(np.max(np.abs(np.diff(self.forces[start:]))))


async def fly(model: UdpFlightModel, seconds: float, stick, out: Rendered, *,
              each=None) -> None:  # type: ignore[no-untyped-def]
    """Frames in real time (the peer runs in real time); nothing waits on a result."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    for n in range(round(seconds / T_FRAME)):
        t = n * T_FRAME
        if each is not None:
            each(n)
        x = stick(t)
        out.add(model.step(controls(x, t)), x)
        await asyncio.sleep(max(0.0, t0 + (n + 1) * T_FRAME - loop.time()))


def embedded_nz(seconds: float, stick) -> tuple[float, np.ndarray]:  # type: ignore[no-untyped-def]
    m = JSBSimModel(FlightConfig(aircraft="T38", altitude_ft=10_000, airspeed_kts=300), T_FRAME)
    return m.trim_state.n_z_g, np.array(
        [m.step(controls(stick(n * T_FRAME), n * T_FRAME)).n_z_g
         for n in range(round(seconds / T_FRAME))])


@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_pull_up_matches_embedded_then_fades_when_the_peer_dies(tmp_path: Path) -> None:
    ports = free_udp_ports(2)
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, T_FRAME)
    dump = tmp_path / "props.json"
    peer = start_peer(ports, 300, dump)
    run = Rendered()
    try:
        await model.wait_for_packets(10, timeout_s=20)

        def stick(t: float) -> float:
            return STEP_X_M if t >= 1.0 else 0.0
        await fly(model, 4.0, stick, run)
        peer.send_signal(signal.SIGTERM)  # the peer writes its property tree and exits
        peer.wait(timeout=20)
        await fly(model, 2.0, lambda t: STEP_X_M, run)  # the pull held
    finally:
        stop(peer)
        model.close()
    kill = round(4.0 / T_FRAME)
    emb_trim, emb_nz = embedded_nz(4.0, stick)
    udp_nz = np.array([s.n_z_g for s in run.states[:kill]])
    first = run.states[0]
    assert first.n_z_g == pytest.approx(emb_trim, abs=2e-3)  # JSBSim's packets decode right
    assert emb_nz.max() > 1.3  # a real pull
    assert udp_nz.max() == pytest.approx(emb_nz.max(), rel=0.05)
    trim = model.trim_state
    assert trim is not None and trim.n_z_g == pytest.approx(emb_trim, abs=5e-3)  # measured
    # the peer applied our records by the shipped file: only the elevator moved
    tree = json.loads(dump.read_text())
    before = flightgear_properties()
    changed = {k for k, v in tree["props"].items() if v != before.get(k)}
    assert changed <= {"/controls/flight/elevator", "/controls/flight/elevator-trim"}
    assert tree["records"] > 100 and tree["wrong_length"] == 0
    assert tree["props"]["/controls/flight/elevator"] == pytest.approx(-STEP_X_M / 0.15)
    # the elevator-trim the peer holds is JSBSim's own trim, never written by us
    assert tree["props"]["/controls/flight/elevator-trim"] == pytest.approx(
        first.pitch_trim_norm, rel=1e-5)
    # killed: held, stale, faded to the static feel without a force step
    after = run.states[kill:]
    assert after[-1].feel_blend == 0.0 and after[-1].stale
    assert run.forces[-1] == pytest.approx(STATIC.gradient_n_per_m * STEP_X_M)
    span = max(abs(f - STATIC.gradient_n_per_m * STEP_X_M) for f in run.forces[kill - 64:kill])
    assert span > 2.0  # the flight-driven feel really differed from the static one
    assert run.max_step(kill) <= 1.5 * T_FRAME / cfg.fade_s * span * 1.05 + 1e-9


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_trim_followed_across_a_peer_restart_at_another_speed() -> None:
    """The peer flies at 300 kt, dies, and comes back trimmed at 400 kt on the same
    ports: we never wrote its trim, so hands-off it flies trimmed at once; the
    link measures the new trim and the bob weight's reference follows it."""
    ports = free_udp_ports(2)
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, T_FRAME)
    peer = start_peer(ports, 300)
    first, second = Rendered(), Rendered()
    try:
        await model.wait_for_packets(10, timeout_s=20)
        await fly(model, 2.0, lambda t: 0.0, first)
        trim_300 = model.trim_state
        stop(peer)
        peer = start_peer(ports, 400)
        await fly(model, 8.0, lambda t: 0.0, second)
    finally:
        stop(peer)
        model.close()
    assert trim_300 is not None
    late = [s for s in second.states[-round(4.0 / T_FRAME):]]
    assert all(not s.stale and s.feel_blend == 1.0 for s in late)
    assert max(abs(s.n_z_g - 1.0) for s in late) < 0.05  # hands-off, trimmed
    assert late[-1].calibrated_airspeed_m_per_s == pytest.approx(400 * 1852 / 3600, rel=0.02)
    trim_400 = model.trim_state
    assert trim_400 is not None and trim_400.pitch_trim_norm != pytest.approx(
        trim_300.pitch_trim_norm, abs=1e-3)  # a different trim, the peer's own
    assert late[-1].trim_n_z_g == trim_400.n_z_g  # the bob weight's reference followed
    assert second.memory.n_trim_g == trim_400.n_z_g
    assert model.counters()["fades"] >= 1


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_absurd_packets_interleaved_are_rejected_without_a_force_step() -> None:
    """40 g at 2000 kt from the peer's address, one every frame amid its stream:
    each rejected and counted; the largest force step between frames is no larger
    than in the same pull-up without them."""
    def stick(t: float) -> float:
        return STEP_X_M if t >= 1.0 else 0.0

    runs: dict[str, Rendered] = {}
    counts: dict[str, dict[str, int]] = {}
    for name in ("clean", "absurd"):
        ports = free_udp_ports(2)
        model = await UdpFlightModel.open(
            FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}"), T_FRAME)
        peer = start_peer(ports, 300)
        runs[name] = run = Rendered()
        bad = FGNetFDM()
        bad.version, bad.A_Z_pilot, bad.vcas, bad.altitude = 24, -40 * G_FT, 2000.0, 3048.0
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.bind(("127.0.0.1", 0))

        def inject(n: int, tx: socket.socket = tx, ports: list[int] = ports,
                   bad: bytes = bytes(bad), name: str = name) -> None:
            if name == "absurd":
                tx.sendto(bad, ("127.0.0.1", ports[0]))
        try:
            await model.wait_for_packets(10, timeout_s=20)
            await fly(model, 4.0, stick, run, each=inject)
        finally:
            tx.close()
            stop(peer)
            counts[name] = model.counters()
            model.close()
    clean, absurd = runs["clean"], runs["absurd"]
    assert counts["absurd"]["n_z_range"] >= 200 and counts["clean"]["implausible"] == 0
    assert counts["absurd"]["fades"] == 0
    assert max(s.n_z_g for s in absurd.states) < 2.0  # none of it reached the feel
    settled = round(0.5 / T_FRAME)  # past the fade-in at the start
    assert absurd.max_step(settled) <= clean.max_step(settled) * 1.1 + 0.05
    assert max(absurd.forces) == pytest.approx(max(clean.forces), rel=0.1)
