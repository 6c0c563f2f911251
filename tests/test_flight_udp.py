"""The UDP link (loader_rt.flight.udp) on loopback: bad datagrams counted,
stale data held then faded and recovered without a step, the controls packet
read back by the ctypes transcription of net_ctrls.hxx, port in use, and a
real JSBSim process as the peer (tests/fg_peer.py): the same n_z peak as the
embedded model, and a smooth fade to the static feel when it is killed."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fg_reference import FGNetCtrls, FGNetFDM

from loader_rt.feel.schedule import make_schedule
from loader_rt.flight.bobweight import initial_bob_state
from loader_rt.flight.config import BobWeightMode, FlightConfig
from loader_rt.flight.factory import open_flight_model
from loader_rt.flight.feel_input import StaticFeel, flight_feel
from loader_rt.flight.jsbsim_model import JSBSimModel
from loader_rt.flight.model import ControlInput, Controls, FlightLinkError, FlightModel
from loader_rt.flight.udp import UdpFlightModel
from loader_rt.messages import Axis

G_FT = 9.80665 / 0.3048
PEER = Path(__file__).with_name("fg_peer.py")


def free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def fdm_packet(n_z: float = 1.0, vcas_kt: float = 300.0, trim: float = -0.1,
               altitude_m: float = 3048.0) -> bytes:
    p = FGNetFDM()
    p.version, p.A_Z_pilot, p.vcas, p.altitude, p.elevator_trim_tab = (
        24, -n_z * G_FT, vcas_kt, altitude_m, trim)
    return bytes(p)


def controls(x_m: float, t: float = 0.0) -> Controls:
    return Controls(t, {Axis.PITCH: ControlInput(x_m)})


@pytest.fixture
def ports() -> list[int]:
    return free_ports(2)


@contextlib.contextmanager
def udp_socket(host: str = "127.0.0.1", port: int = 0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        yield s
    finally:
        s.close()


@pytest.mark.asyncio
async def test_bad_datagrams_are_counted_and_never_raise(ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01, latch_after_packets=1)
    assert isinstance(model, FlightModel)
    good = fdm_packet(n_z=1.5)
    try:
        with udp_socket() as tx, udp_socket("127.0.0.2") as foreign:
            for bad in (b"", b"\x00\x00\x00", good[:100], good + b"\x00", b"\x00\x00\x00\x19" + good[4:],
                        fdm_packet(n_z=math.nan), fdm_packet(vcas_kt=math.inf)):
                tx.sendto(bad, ("127.0.0.1", ports[0]))
            foreign.sendto(good, ("127.0.0.1", ports[0]))
            tx.sendto(good, ("127.0.0.1", ports[0]))
            await model.wait_for_packets(1, timeout_s=5)
        c = model.counters()
        assert (c["short"], c["oversize"], c["version"], c["nonfinite"], c["foreign"],
                c["packets"], c["datagrams"]) == (3, 1, 1, 2, 1, 1, 9)
        s = model.step(controls(0.0))
        assert s.n_z_g == pytest.approx(1.5, rel=1e-6) and not s.stale
    finally:
        model.close()


@pytest.mark.asyncio
async def test_controls_go_out_after_the_trim_latch(ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01, latch_after_packets=2)
    try:
        with udp_socket() as tx, udp_socket("127.0.0.1", ports[1]) as rx:
            rx.settimeout(5.0)
            tx.sendto(fdm_packet(trim=0.0), ("127.0.0.1", ports[0]))  # pre-trim, like JSBSim's first
            await model.wait_for_packets(1)
            model.step(controls(0.03))
            assert model.counters()["sent"] == 0 and model.pitch_trim_norm is None
            tx.sendto(fdm_packet(trim=-0.115), ("127.0.0.1", ports[0]))
            await model.wait_for_packets(2)
            model.step(controls(0.03))
            c = FGNetCtrls.from_buffer_copy(await asyncio.to_thread(rx.recv, 2048))
            assert c.version == 27
            assert c.elevator == pytest.approx(-0.03 / 0.15)  # pull is nose up: FG elevator -1
            assert c.elevator_trim == pytest.approx(-0.115, rel=1e-6)
            assert (c.aileron, c.rudder) == (0.0, 0.0)
            # the latched trim holds whatever the simulator reports next
            tx.sendto(fdm_packet(trim=0.3), ("127.0.0.1", ports[0]))
            await model.wait_for_packets(3)
            model.step(controls(0.0))
            c = FGNetCtrls.from_buffer_copy(await asyncio.to_thread(rx.recv, 2048))
            assert c.elevator_trim == pytest.approx(-0.115, rel=1e-6) and c.elevator == 0.0
    finally:
        model.close()


@pytest.mark.asyncio
async def test_stale_data_is_held_then_faded_then_recovered(ports: list[int]) -> None:
    T = 0.01
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}", stale_after_frames=3,
                       fade_after_s=0.05, fade_s=0.2)
    model = await UdpFlightModel.open(cfg, T, latch_after_packets=1)
    try:
        with udp_socket() as tx:
            assert model.step(controls(0.0)).feel_blend == 0.0  # nothing yet: static feel
            blends = []
            for k in range(30):  # data every frame: the feel fades in
                tx.sendto(fdm_packet(n_z=1.2), ("127.0.0.1", ports[0]))
                await model.wait_for_packets(k + 1)
                blends.append(model.step(controls(0.0)).feel_blend)
            assert blends[-1] == 1.0
            held = [model.step(controls(0.0)) for _ in range(60)]  # the simulator goes quiet
            assert all(s.n_z_g == pytest.approx(1.2, rel=1e-6) for s in held)  # held
            assert [s.stale for s in held[:3]] == [False, False, True]
            assert held[4].feel_blend == 1.0 and held[-1].feel_blend == 0.0
            assert held[-1].age_s >= 0.0
            c = model.counters()
            assert c["stale_frames"] == 1 + 58 and c["fades"] == 1  # 1: the frame before any data
            tx.sendto(fdm_packet(n_z=2.0), ("127.0.0.1", ports[0]))
            await model.wait_for_packets(31)
            back = model.step(controls(0.0))
            assert back.n_z_g == pytest.approx(2.0, rel=1e-6) and not back.stale
            assert 0.0 < back.feel_blend < 0.1  # recovering, not jumping
        everything = [*blends, *(s.feel_blend for s in held), back.feel_blend]
        assert max(abs(b - a) for a, b in itertools.pairwise(everything)) <= (
            1.5 * T / cfg.fade_s + 1e-12)
    finally:
        model.close()


@pytest.mark.asyncio
async def test_port_in_use_is_one_line(ports: list[int]) -> None:
    with udp_socket("127.0.0.1", ports[0]):
        cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
        with pytest.raises(FlightLinkError) as info:
            await UdpFlightModel.open(cfg, 0.01)
    text = str(info.value)
    assert "\n" not in text and str(ports[0]) in text and "in use" in text


@pytest.mark.asyncio
async def test_factory_opens_embedded_or_link_and_releases_the_port(ports: list[int]) -> None:
    assert isinstance(await open_flight_model(FlightConfig(), 1 / 32), JSBSimModel)
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    with pytest.raises(FlightLinkError, match="no FGNetFDM data"):
        await open_flight_model(cfg, 0.01, wait_s=0.05)
    with udp_socket("127.0.0.1", ports[0]):  # the failed open closed its endpoint
        pass


@pytest.mark.asyncio
async def test_no_data_at_start_is_one_line(ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    try:
        with pytest.raises(FlightLinkError, match="no FGNetFDM data") as info:
            await model.wait_for_packets(1, timeout_s=0.05)
        assert "\n" not in str(info.value)
    finally:
        model.close()


# --------------------------------------------------------------------------- a real JSBSim peer

T_FRAME = 1 / 64
STEP_X_M = 0.01
KILL_S, END_S = 4.0, 6.0
SCHEDULE = make_schedule("dynamic_pressure_pa", (10_000.0, 15_000.0), (1_400.0, 2_000.0))
STATIC_K = 1751.26
KB = 44.48


def stick(t: float) -> float:
    return STEP_X_M if t >= 1.0 else 0.0


STATIC = StaticFeel(gradient_n_per_m=STATIC_K, bob_weight_n_per_g=KB)


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_against_a_jsbsim_process(ports: list[int]) -> None:
    cfg = FlightConfig(aircraft="T38", altitude_ft=10_000, airspeed_kts=300,
                       link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, T_FRAME)
    peer = subprocess.Popen(
        [sys.executable, str(PEER), "T38", "10000", "300", str(ports[0]), str(ports[1]),
         str(1 / 128), "60"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    states, forces = [], []
    try:
        await model.wait_for_packets(10, timeout_s=20)
        memory = None
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for n in range(round(END_S / T_FRAME)):
            t = n * T_FRAME
            if n == round(KILL_S / T_FRAME):
                peer.kill()
                peer.wait()
            s = model.step(controls(stick(t), t))
            if memory is None:
                memory = initial_bob_state(s.n_z_g)  # the simulator's trimmed n_z
                n_trim = s.n_z_g
            # what the loop would render: q-feel spring and bob weight, faded by the link
            memory, feel = flight_feel(STATIC, SCHEDULE, s, memory,
                                       mode=BobWeightMode.MANOEUVRE, period_s=T_FRAME)
            states.append(s)
            forces.append(feel.gradient_n_per_m * stick(t) + feel.bob_n)
            # pace the frames in real time (the peer runs in real time); nothing waits on a result
            await asyncio.sleep(max(0.0, t0 + (n + 1) * T_FRAME - loop.time()))
    finally:
        peer.kill()
        peer.wait()
        model.close()
    kill = round(KILL_S / T_FRAME)
    udp_nz = np.array([s.n_z_g for s in states[:kill]])
    embedded = JSBSimModel(FlightConfig(aircraft="T38", altitude_ft=10_000, airspeed_kts=300),
                           T_FRAME)
    emb_trim = embedded.trim_state.n_z_g
    emb_nz = np.array([embedded.step(controls(stick(n * T_FRAME), n * T_FRAME)).n_z_g
                       for n in range(kill)])
    # JSBSim's own FLIGHTGEAR packets decode to the embedded model's trimmed state
    first, trim = states[0], embedded.trim_state
    assert first.pitch_trim_norm == pytest.approx(trim.pitch_trim_norm, rel=1e-5)
    assert first.calibrated_airspeed_m_per_s == pytest.approx(trim.calibrated_airspeed_m_per_s,
                                                              rel=1e-3)
    assert first.altitude_m == pytest.approx(trim.altitude_m, abs=1.0)
    assert first.n_z_g == pytest.approx(trim.n_z_g, abs=2e-3)
    assert first.dynamic_pressure_pa == pytest.approx(trim.dynamic_pressure_pa, rel=0.01)  # via ISA
    assert emb_nz.max() > 1.3  # a real pull
    assert udp_nz.max() == pytest.approx(emb_nz.max(), rel=0.05)
    assert udp_nz.max() - n_trim == pytest.approx(emb_nz.max() - emb_trim, rel=0.05)
    c = model.counters()
    assert c["packets"] > 100 and c["sent"] > 100
    assert c["short"] == c["oversize"] == c["version"] == c["nonfinite"] == 0
    assert model.packet_rate_hz > 0
    # killed: held, counted stale, faded to the static feel without a force step
    after = states[kill:]
    assert c["stale_frames"] > 0 and c["fades"] == 1
    assert all(s.feel_blend == 1.0 for s in states[kill - 64:kill])
    assert after[-1].feel_blend == 0.0 and after[-1].stale
    assert forces[-1] == pytest.approx(STATIC_K * STEP_X_M)
    span = max(abs(f - STATIC_K * STEP_X_M) for f in forces[kill - 64:kill])
    steps = [abs(b - a) for a, b in zip(forces[kill:], forces[kill + 1:], strict=False)]
    assert max(steps) <= 1.5 * T_FRAME / cfg.fade_s * span * 1.05 + 1e-9
    assert span > 2.0  # the flight-driven feel really differed from the static one
