"""The FlightGear link (loader_rt.flight.udp + flightgear) on loopback: bad and
unknown-version datagrams counted and named, v24 and v25 both read, the controls
record applied as FlightGear applies the shipped generic protocol file (nothing
the profile does not own changes), neutral controls once on fade and on exit,
stale data held then faded and recovered without a step, implausible data
rejected (and a run of it faded), a restarted stream accepted, host names and
IPv6, port in use; and a real JSBSim process as the peer (tests/fg_peer.py)."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import socket

import pytest
from conftest import free_udp_ports
from fg_reference import FGNetFDM, FGNetFDM25, GenericInput, flightgear_properties

from loader_rt.flight.config import FlightConfig, flight_config_from_dict
from loader_rt.flight.factory import open_flight_model
from loader_rt.flight.generic import shipped_file
from loader_rt.flight.jsbsim_model import JSBSimModel
from loader_rt.flight.link import LinkEventKind, LinkState
from loader_rt.flight.model import ControlInput, Controls, FlightLinkError, FlightModel
from loader_rt.flight.udp import UdpFlightModel
from loader_rt.messages import Axis

G_FT = 9.80665 / 0.3048


JSBSIM_CUR_TIME = 1234567890  # what JSBSim's FLIGHTGEAR output writes (FGOutputFG.cpp)


def fdm_packet(n_z: float = 1.0, vcas_kt: float = 300.0, trim: float = -0.1,
               altitude_m: float = 3048.0, version: int = 24,
               cur_time: int = JSBSIM_CUR_TIME) -> bytes:
    """A packet as JSBSim sends it (``cur_time``: a real FlightGear's is the time)."""
    p = FGNetFDM() if version == 24 else FGNetFDM25()
    p.version, p.A_Z_pilot, p.vcas, p.altitude, p.elevator_trim_tab, p.cur_time = (
        version, -n_z * G_FT, vcas_kt, altitude_m, trim, cur_time)
    return bytes(p)


def controls(x_m: float, t: float = 0.0, **axes: float) -> Controls:
    inputs = {Axis.PITCH: ControlInput(x_m)}
    inputs.update({Axis[k.upper()]: ControlInput(v) for k, v in axes.items()})
    return Controls(t, inputs)


@pytest.fixture
def ports() -> list[int]:
    return free_udp_ports(2)


@contextlib.contextmanager
def udp_socket(host: str = "127.0.0.1", port: int = 0, family: int = socket.AF_INET):
    s = socket.socket(family, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        yield s
    finally:
        s.close()


def drain(s: socket.socket) -> list[bytes]:
    s.setblocking(False)
    out = []
    with contextlib.suppress(BlockingIOError):
        while True:
            out.append(s.recv(4096))
    return out


async def feed(model: UdpFlightModel, tx: socket.socket, port: int, packet: bytes,
               host: str = "127.0.0.1") -> None:
    """Send one packet and wait until the endpoint has seen it (no timing)."""
    n = model.counters()["datagrams"]
    tx.sendto(packet, (host, port))
    while model.counters()["datagrams"] == n:
        await asyncio.sleep(0)


async def paced(model: UdpFlightModel, tx: socket.socket, port: int, packet: bytes,
                c: Controls, period_s: float = 0.01) -> None:
    """Feed one packet, step one frame, and let ``period_s`` pass on the link's own
    clock (the trim tracker measures settling in the time packets arrive over)."""
    loop = asyncio.get_running_loop()
    t = loop.time()
    await feed(model, tx, port, packet)
    model.step(c)
    while loop.time() - t < period_s:
        await asyncio.sleep(0.002)


@pytest.mark.asyncio
async def test_bad_and_unknown_datagrams_are_counted_and_named(ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    assert isinstance(model, FlightModel)
    good = fdm_packet(n_z=1.5)
    try:
        with udp_socket() as tx, udp_socket("127.0.0.2") as foreign:
            for bad in (b"", b"\x00\x00\x00", good[:100], good + b"\x00",
                        b"\x00\x00\x00\x1a" + good[4:], b"\x00\x00\x00\x1a" + good[4:],
                        fdm_packet(n_z=math.nan), fdm_packet(vcas_kt=math.inf)):
                await feed(model, tx, ports[0], bad)
            await feed(model, foreign, ports[0], good)
            with pytest.raises(FlightLinkError) as info:
                await model.wait_for_packets(1, timeout_s=0.01)
            text = str(info.value)
            assert "\n" not in text and "2 of version v26" in text and "1 from another" in text
            await feed(model, tx, ports[0], good)
            await feed(model, tx, ports[0], fdm_packet(n_z=1.6, version=25))  # v25 is read too
            await model.wait_for_packets(2, timeout_s=5)
        c = model.counters()
        assert (c["short"], c["oversize"], c["version"], c["nonfinite"], c["foreign"],
                c["packets"], c["datagrams"]) == (3, 1, 2, 2, 1, 2, 11)
        s = model.step(controls(0.0))
        assert s.n_z_g == pytest.approx(1.6, rel=1e-6) and not s.stale
        events = model.take_events()
        assert [e.kind for e in events] == [LinkEventKind.LINK_VERSION]
        assert "version 26" in events[0].detail
    finally:
        model.close()


@pytest.mark.asyncio
async def test_only_v26_data_is_refused_naming_the_version(ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    with udp_socket() as tx:
        async def sender() -> None:
            for _ in range(20):
                tx.sendto(b"\x00\x00\x00\x1a" + bytes(548), ("127.0.0.1", ports[0]))
                await asyncio.sleep(0.005)
        task = asyncio.create_task(sender())
        with pytest.raises(FlightLinkError) as info:
            await open_flight_model(cfg, 0.01, wait_s=0.3)
        await task
    text = str(info.value)
    assert "v26" in text and "does not read" in text and "FGNetFDM v24/v25" in text


PROFILES = {
    "pitch": {},
    "three-axis": {"axes": {"pitch": {}, "roll": {}, "yaw": {}}},
    "pitch-owns-trim": {"owns_trim": True},
}


@pytest.mark.parametrize("name", list(PROFILES))
@pytest.mark.asyncio
async def test_controls_applied_as_flightgear_applies_them_touch_only_owned(
        ports: list[int], name: str) -> None:
    """Every record we send, applied with the shipped protocol file by the generic
    protocol's rules: only the owned flight controls change, and trim only when
    owned (then it starts at the simulator's own, settled trim)."""
    cfg = flight_config_from_dict({**PROFILES[name], "link": f"fg:127.0.0.1:{ports[0]}:{ports[1]}"})
    owned = {"/controls/flight/" + c for c in cfg.controls}
    if cfg.owns_trim:
        owned.add("/controls/flight/elevator-trim")
    generic = GenericInput(str(shipped_file(cfg.controls, cfg.owns_trim)))
    before = flightgear_properties()
    props = dict(before)
    model = await UdpFlightModel.open(cfg, 0.01)
    records: list[bytes] = []
    try:
        with udp_socket() as tx, udp_socket("127.0.0.1", ports[1]) as rx:
            for k in range(150):  # 1.5 s of steady data: hands off 1.2 s (the trim
                # settles after 1 s), then the stick moves
                x = 1.0 if k >= 120 else 0.0
                await paced(model, tx, ports[0], fdm_packet(n_z=0.99, trim=-0.0825),
                            controls(0.03 * x, k * 0.01, roll=-0.02 * x, yaw=0.01 * x))
                records += drain(rx)
            await asyncio.sleep(0.05)
            records += drain(rx)
    finally:
        model.close()
    assert records and all(generic.apply(r, props) for r in records)
    changed = {k for k in before if props[k] != before[k]}
    assert changed <= owned
    assert set(props) == set(before)  # nothing outside the tree either
    expect = {"/controls/flight/elevator": -0.2, "/controls/flight/aileron": -0.02 / 0.15,
              "/controls/flight/rudder": 0.01 / 0.15}
    for prop in owned - {"/controls/flight/elevator-trim"}:
        assert props[prop] == pytest.approx(expect[prop])  # the last record: the stick
    if cfg.owns_trim:
        assert props["/controls/flight/elevator-trim"] == pytest.approx(-0.0825, rel=1e-6)
        assert len(records) < 150  # nothing sent before the trim was known
    else:
        assert props["/controls/flight/elevator-trim"] == before["/controls/flight/elevator-trim"]


@pytest.mark.asyncio
async def test_neutral_once_on_fade_and_on_exit(ports: list[int]) -> None:
    T = 0.01
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}", fade_after_s=0.05, fade_s=0.1)
    generic = GenericInput(str(shipped_file(cfg.controls, False)))
    model = await UdpFlightModel.open(cfg, T)
    try:
        with udp_socket() as tx, udp_socket("127.0.0.1", ports[1]) as rx:
            for _ in range(10):
                await feed(model, tx, ports[0], fdm_packet())
                model.step(controls(0.05))
            await asyncio.sleep(0.02)
            assert len(drain(rx)) == 10
            for _ in range(30):  # the simulator goes quiet: hold, then fade
                model.step(controls(0.05))
            await asyncio.sleep(0.02)
            quiet = drain(rx)
            props = flightgear_properties()
            assert [generic.apply(r, props) for r in quiet] == [True] * len(quiet)
            # held for the hold time (the stick still commands), then one neutral record
            assert len(quiet) == 6 and props["/controls/flight/elevator"] == 0.0
            assert model.counters()["fades"] == 1
            await feed(model, tx, ports[0], fdm_packet())  # data back: commanding again
            model.step(controls(0.05))
            model.close()
            await model.wait_closed()
            last = drain(rx)
            assert len(last) == 2
            generic.apply(last[0], props)
            assert props["/controls/flight/elevator"] == pytest.approx(-1 / 3)
            generic.apply(last[1], props)
            assert props["/controls/flight/elevator"] == 0.0  # neutral on exit
    finally:
        model.close()


@pytest.mark.asyncio
async def test_stale_data_is_held_then_faded_then_recovered(ports: list[int]) -> None:
    T = 0.01
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}", stale_after_frames=3,
                       fade_after_s=0.05, fade_s=0.2)
    model = await UdpFlightModel.open(cfg, T)
    try:
        with udp_socket() as tx:
            assert model.step(controls(0.0)).feel_blend == 0.0  # nothing yet: static feel
            assert model.link_state is LinkState.WAITING
            blends = []
            for _ in range(30):  # data every frame: the feel fades in
                await feed(model, tx, ports[0], fdm_packet(n_z=1.2))
                blends.append(model.step(controls(0.0)).feel_blend)
            assert blends[-1] == 1.0 and model.link_state is LinkState.LIVE
            held = [model.step(controls(0.0)) for _ in range(60)]  # the simulator goes quiet
            assert all(s.n_z_g == pytest.approx(1.2, rel=1e-6) for s in held)  # held
            assert [s.stale for s in held[:3]] == [False, False, True]
            assert held[4].feel_blend == 1.0 and held[-1].feel_blend == 0.0
            assert model.link_state is LinkState.FADED
            c = model.counters()
            assert c["stale_frames"] == 1 + 58 and c["fades"] == 1  # 1: the frame before any data
            await feed(model, tx, ports[0], fdm_packet(n_z=2.0))
            back = model.step(controls(0.0))
            assert back.n_z_g == pytest.approx(2.0, rel=1e-6) and not back.stale
            assert 0.0 < back.feel_blend < 0.1  # recovering, not jumping
            kinds = [e.kind for e in model.take_events()]
            assert kinds == [LinkEventKind.LINK_LOST, LinkEventKind.LINK_FADED,
                             LinkEventKind.LINK_BACK]
        everything = [*blends, *(s.feel_blend for s in held), back.feel_blend]
        assert max(abs(b - a) for a, b in itertools.pairwise(everything)) <= (
            1.5 * T / cfg.fade_s + 1e-12)
    finally:
        model.close()


@pytest.mark.asyncio
async def test_implausible_data_is_rejected_and_a_run_of_it_fades(ports: list[int]) -> None:
    T = 0.01
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}", fade_s=0.1)
    model = await UdpFlightModel.open(cfg, T)
    try:
        with udp_socket() as tx:
            for _ in range(20):
                await feed(model, tx, ports[0], fdm_packet(n_z=1.0))
                model.step(controls(0.0))
            # interleaved absurd packets: each rejected, the good stream goes on, no fade
            for _ in range(20):
                await feed(model, tx, ports[0], fdm_packet(n_z=40.0, vcas_kt=2000.0))
                await feed(model, tx, ports[0], fdm_packet(n_z=1.01))
                s = model.step(controls(0.0))
                assert s.n_z_g == pytest.approx(1.01, rel=1e-6) and s.feel_blend == 1.0
            # a jump inside the ranges but faster than any airframe: rejected too
            await feed(model, tx, ports[0], fdm_packet(n_z=6.0))
            assert model.step(controls(0.0)).n_z_g == pytest.approx(1.01, rel=1e-6)
            c = model.counters()
            assert (c["n_z_range"], c["n_z_rate"], c["implausible"]) == (20, 1, 21)
            assert c["fades"] == 0
            # a run of them: stale at once, the feel fades
            for _ in range(3):
                await feed(model, tx, ports[0], fdm_packet(n_z=40.0))
            faded = [model.step(controls(0.0)) for _ in range(20)]
            assert faded[0].stale and faded[-1].feel_blend == 0.0
            assert model.counters()["fades"] == 1
            kinds = [e.kind for e in model.take_events()]
            assert LinkEventKind.LINK_IMPLAUSIBLE in kinds and LinkEventKind.LINK_FADED in kinds
            assert LinkEventKind.LINK_LOST in kinds
    finally:
        model.close()


@pytest.mark.asyncio
async def test_a_restarted_stream_is_accepted_and_its_trim_measured_again(
        ports: list[int]) -> None:
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    try:
        with udp_socket() as tx:
            async def pace(packet: bytes) -> None:
                await paced(model, tx, ports[0], packet, controls(0.0))

            for _ in range(120):
                await pace(fdm_packet(n_z=0.99, vcas_kt=300.0))
            trim = model.trim_state
            assert trim is not None and trim.n_z_g == pytest.approx(0.99, abs=1e-6)
            assert model.state.trim_n_z_g == pytest.approx(0.99, abs=1e-6)
            # the simulator restarts elsewhere: a jump in q (and n_z), self-consistent
            for _ in range(16):
                await pace(fdm_packet(n_z=0.8, vcas_kt=450.0))
            assert model.counters()["restarts"] == 1
            assert model.trim_state is None  # measuring again
            for _ in range(120):
                await pace(fdm_packet(n_z=0.97, vcas_kt=450.0))
            trim = model.trim_state
            assert trim is not None and trim.n_z_g == pytest.approx(0.97, abs=1e-6)
            assert LinkEventKind.LINK_RESTARTED in [e.kind for e in model.take_events()]
    finally:
        model.close()


@pytest.mark.parametrize(("host", "family"), [
    ("localhost", socket.AF_INET), ("::1", socket.AF_INET6), ("[::1]", socket.AF_INET6)],
    ids=["hostname", "ipv6", "ipv6-brackets"])
@pytest.mark.asyncio
async def test_host_names_and_ipv6(host: str, family: int) -> None:
    ports = free_udp_ports(2, family)
    cfg = FlightConfig(link=f"fg:{host}:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    me = "::1" if family == socket.AF_INET6 else "127.0.0.1"
    try:
        with udp_socket(me, family=family) as tx, udp_socket(me, ports[1], family) as rx:
            rx.settimeout(5.0)
            await feed(model, tx, ports[0], fdm_packet(n_z=1.3), host=me)
            assert model.step(controls(0.015)).n_z_g == pytest.approx(1.3, rel=1e-6)
            data = await asyncio.to_thread(rx.recv, 64)
            assert len(data) == 8  # the elevator record came back over the same family
    finally:
        model.close()


@pytest.mark.asyncio
async def test_port_in_use_and_unknown_host_are_one_line(ports: list[int]) -> None:
    with udp_socket("127.0.0.1", ports[0]):
        cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
        with pytest.raises(FlightLinkError) as info:
            await UdpFlightModel.open(cfg, 0.01)
    text = str(info.value)
    assert "\n" not in text and str(ports[0]) in text and "in use" in text
    cfg = FlightConfig(link="fg:no-such-host.invalid:5500:5501")
    with pytest.raises(FlightLinkError, match=r"cannot resolve host 'no-such-host\.invalid'"):
        await UdpFlightModel.open(cfg, 0.01)


@pytest.mark.asyncio
async def test_factory_opens_embedded_or_link_and_releases_the_port(ports: list[int]) -> None:
    assert isinstance(await open_flight_model(FlightConfig(), 1 / 32), JSBSimModel)
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    with pytest.raises(FlightLinkError, match="no FGNetFDM v24/v25 data"):
        await open_flight_model(cfg, 0.01, wait_s=0.05)
    with udp_socket("127.0.0.1", ports[0]):  # the failed open closed its endpoint
        pass


@pytest.mark.asyncio
async def test_a_steady_pull_is_not_taken_for_the_trim(ports: list[int]) -> None:
    """Steady data with the stick held back is a manoeuvre, not trim: the trim is the
    first steady stretch hands off (else the bob weight's reference would jump to the
    pull's n_z and its force vanish in one frame)."""
    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    try:
        with udp_socket() as tx:
            for _ in range(150):  # 1.5 s at a steady 1.3 g, the stick held at 3 cm
                await paced(model, tx, ports[0], fdm_packet(n_z=1.3), controls(0.03))
            assert model.trim_state is None and math.isnan(model.state.trim_n_z_g)
            for _ in range(120):  # hands off
                await paced(model, tx, ports[0], fdm_packet(n_z=0.99), controls(0.001))
            trim = model.trim_state
            assert trim is not None and trim.n_z_g == pytest.approx(0.99, abs=1e-6)
    finally:
        model.close()


@pytest.mark.asyncio
async def test_flightgear_reports_no_trim_and_owning_it_is_refused(ports: list[int]) -> None:
    """A real FlightGear's packet (its cur_time is the time) carries no pilot trim: the
    trim reads as unknown, never as 0, and a profile that owns trim is refused before
    anything engages (it would have nothing to start from)."""
    from loader_rt.flight.factory import open_flight_model

    cfg = FlightConfig(link=f"fg:127.0.0.1:{ports[0]}:{ports[1]}")
    model = await UdpFlightModel.open(cfg, 0.01)
    try:
        with udp_socket() as tx:
            for _ in range(120):
                await paced(model, tx, ports[0], fdm_packet(n_z=0.99, cur_time=1_766_000_000),
                            controls(0.0))
        assert math.isnan(model.state.pitch_trim_norm)
        trim = model.trim_state
        assert trim is not None and trim.n_z_g == pytest.approx(0.99, abs=1e-6)
        assert math.isnan(trim.pitch_trim_norm)
    finally:
        model.close()
    cfg = flight_config_from_dict({"owns_trim": True,
                                   "link": f"fg:127.0.0.1:{ports[0]}:{ports[1]}"})
    with udp_socket() as tx:
        async def sender() -> None:
            for _ in range(200):
                tx.sendto(fdm_packet(n_z=0.99, cur_time=1_766_000_000), ("127.0.0.1", ports[0]))
                await asyncio.sleep(0.01)
        task = asyncio.create_task(sender())
        with pytest.raises(FlightLinkError, match="does not report its pitch trim") as info:
            await open_flight_model(cfg, 0.01, wait_s=1.8)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert "\n" not in str(info.value)
