"""The X-Plane link (``--flight xplane:HOST:PORT``): our RREF and DREF packets
against an independent X-Plane UDP implementation from the package index
(pyxpudpserver), the RREF answers decoded, and the daemon flying an emulated
X-Plane endpoint driven by JSBSim (tests/xp_peer.py), over IPv4 and IPv6:
hands-off trimmed for 10 s, the embedded model's stick force per g within 5 %,
the joystick override set for the owned axis only and released on exit, the
subscriptions ended, and every packet we sent decoded."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import signal
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import pyxpudpserver
from hypothesis import given
from hypothesis import strategies as st
from pyxpudpserver.XPlaneUDPServer import XPlaneUDPServer

from loader_rt.config import load_profile
from loader_rt.flight.config import FlightConfig, flight_config_from_dict
from loader_rt.flight.link import LinkSample, WireReject
from loader_rt.flight.xplane import (
    OVERRIDE,
    SUBSCRIPTIONS,
    YOKE,
    XPlaneWire,
    dref,
    rref_request,
    rref_values,
)
from loader_rt.runtime.daemon import Daemon, RunOptions
from loader_rt.runtime.events import LoopEventKind

# the package builds one instance at import, with a socket it never closes: close it
# (the instances used here are our own, closed after each use)
pyxpudpserver.pyXPUDPServer.sendSock.close()

PEER = Path(__file__).with_name("xp_peer.py")
T38 = load_profile("t38-pitch")
FLIGHT = flight_config_from_dict(dict(T38.flight))


# --------------------------------------------------------------- the independent library


class Library:
    """pyxpudpserver encoding the same requests, its packets caught on loopback (its
    own code and sockets; not ``initialiseUDP``, which joins X-Plane's multicast
    beacon group: this workspace stays on unicast loopback)."""

    def __init__(self) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(5.0)
        self.srv = XPlaneUDPServer()
        self.srv.XPAddress = self.rx.getsockname()
        self.rref_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self) -> None:
        for s in (self.rx, self.srv.sendSock, self.rref_sock):
            s.close()

    def dref(self, name: str, value: float) -> bytes:
        self.srv.sendXPDref(name, 0, value)
        return self.rx.recv(2048)

    def rref(self, name: str, index: int, freq: int) -> bytes:
        self.srv.datarefsIndices[index] = [name, self.rref_sock]
        self.rref_sock.setblocking(True)
        self.srv._XPlaneUDPServer__sendRREFmessage(index, frequency=freq)
        return self.rx.recv(2048)


@pytest.fixture
def library():  # type: ignore[no-untyped-def]
    lib = Library()
    yield lib
    lib.close()


def cstring(raw: bytes) -> bytes:
    return raw.split(b"\0", 1)[0]


def same_request(ours: bytes, theirs: bytes, *, index_suffix: bool) -> None:
    """Ours and the library's encoding of one request are the same X-Plane request:
    same length, same 4-letter header, same binary fields, same dataref up to its
    NUL. X-Plane ignores the 5th header byte and what follows the NUL (the library
    writes ``'0'`` after ``DREF`` and pads names with spaces); it always writes
    ``name[0]`` in a DREF."""
    assert len(ours) == len(theirs)
    assert ours[:4] == theirs[:4] and ours[4] == 0
    body = 9 if ours[:4] == b"DREF" else 13
    assert ours[5:body] == theirs[5:body]
    name = cstring(ours[body:])
    assert cstring(theirs[body:]) == (name + b"[0]" if index_suffix else name)
    assert set(ours[body + len(name):]) == {0}


def check_with_library(lib: Library, packet: bytes) -> str:
    """Decode ``packet`` by the library's encoding of what it claims to be."""
    if packet[:4] == b"DREF":
        (value,) = struct.unpack_from("<f", packet, 5)
        same_request(packet, lib.dref(cstring(packet[9:]).decode(), value), index_suffix=True)
        return "DREF"
    assert packet[:4] == b"RREF", packet[:8]
    freq, index = struct.unpack_from("<ii", packet, 5)
    same_request(packet, lib.rref(cstring(packet[13:]).decode(), index, freq),
                 index_suffix=False)
    return "RREF"


@given(st.sampled_from(sorted(YOKE.values()) + sorted(OVERRIDE.values())),
       st.floats(-1.0, 1.0, width=32))
def test_our_dref_is_the_librarys(name: str, value: float) -> None:
    lib = Library()
    try:
        same_request(dref(name, value), lib.dref(name, value), index_suffix=True)
    finally:
        lib.close()


def test_our_rref_requests_are_the_librarys(library: Library) -> None:
    for index, name in enumerate(SUBSCRIPTIONS):
        for freq in (0, 1, 60, 100):
            same_request(rref_request(name, index, freq), library.rref(name, index, freq),
                         index_suffix=False)


def _answer(pairs: list[tuple[int, float]]) -> bytes:
    return b"RREF," + b"".join(struct.pack("<if", i, v) for i, v in pairs)


def test_rref_answers_decode_into_samples() -> None:
    wire = XPlaneWire(FlightConfig(link="xplane:127.0.0.1:49000"))
    values = [1.25, 300.0, 180.0, 0.9, 3048.0, 0.12, 0.0]
    assert wire.decode(_answer(list(enumerate(values))[1:])) is None  # no g_nrml yet
    s = wire.decode(_answer([(i, v) for i, v in enumerate(values)] + [(99, 5.0)]))
    assert isinstance(s, LinkSample)
    assert s.n_z_g == pytest.approx(1.25)
    assert s.calibrated_airspeed_m_per_s == pytest.approx(300 * 1852 / 3600)
    assert s.dynamic_pressure_pa == pytest.approx(0.5 * 0.9 * 180.0 ** 2, rel=1e-6)
    assert s.pitch_trim_norm == pytest.approx(-0.12)  # X-Plane's + nose up, ours + nose down
    assert (s.altitude_m, s.on_ground) == (3048.0, False)
    assert wire.decode(_answer([(0, float("nan"))])) == WireReject("nonfinite")
    assert wire.decode(b"RREF,\x00\x00") == WireReject("malformed")
    assert wire.decode(b"DATA*" + bytes(36)) == WireReject("malformed")


@given(st.binary(max_size=600))
def test_any_bytes_decode_or_reject_never_raise(data: bytes) -> None:
    wire = XPlaneWire(FlightConfig(link="xplane:127.0.0.1:49000"))
    assert wire.decode(data) is None or isinstance(wire.decode(data), LinkSample | WireReject)
    assert isinstance(rref_values(data), list | WireReject)


def test_only_owned_axes_are_written_and_overridden() -> None:
    cfg = flight_config_from_dict({"link": "xplane:127.0.0.1:49000",
                                   "axes": {"pitch": {}, "yaw": {}}})
    wire = XPlaneWire(cfg)
    first = wire.controls({"elevator": 0.5, "rudder": -0.25}, None)
    names = [cstring(p[9:]).decode() for p in first]
    assert names == [OVERRIDE["elevator"], OVERRIDE["rudder"], YOKE["elevator"], YOKE["rudder"]]
    values = [struct.unpack_from("<f", p, 5)[0] for p in first]
    assert values == [1.0, 1.0, -0.5, -0.25]  # elevator +1 nose down = yoke pushed
    assert len(wire.controls({"elevator": 0.5}, 0.3)) == 2  # overrides once; trim not owned
    again = [cstring(p[9:]).decode() for p in wire.start() if p[:4] == b"DREF"]
    assert again == [OVERRIDE["elevator"], OVERRIDE["rudder"]]  # a restarted X-Plane forgot
    stop = wire.stop(None)
    released = {cstring(p[9:]).decode(): struct.unpack_from("<f", p, 5)[0]
                for p in stop if p[:4] == b"DREF"}
    assert released == {YOKE["elevator"]: 0.0, YOKE["rudder"]: 0.0,
                        OVERRIDE["elevator"]: 0.0, OVERRIDE["rudder"]: 0.0}
    ends = [p for p in stop if p[:4] == b"RREF"]
    assert len(ends) == len(SUBSCRIPTIONS) and all(
        struct.unpack_from("<i", p, 5)[0] == 0 for p in ends)


# --------------------------------------------------------------- an emulated X-Plane


def _free_port(family: int, host: str) -> int:
    s = socket.socket(family, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return int(port)


def _ready(peer: subprocess.Popen[str]) -> None:
    """Wait (bounded) until the emulated X-Plane has trimmed its model and listens: the
    daemon's 5-s start-up wait is for a simulator already flying, not for JSBSim's
    start on a loaded machine."""
    assert peer.stdout is not None
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(peer.stdout.readline()), daemon=True)
    reader.start()
    reader.join(60.0)
    assert got and got[0].strip() == "ready", "the emulated X-Plane did not start"


def _fly(host: str, seconds: float, pilot: str, log: Path) -> tuple[Daemon, dict, dict]:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    port = _free_port(family, host)
    peer = subprocess.Popen([sys.executable, str(PEER), host, str(port), "10000", "300",
                             str(1 / 120), "60", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    spec = f"xplane:[{host}]:{port}" if ":" in host else f"xplane:{host}:{port}"
    try:
        _ready(peer)
        daemon = Daemon(T38, RunOptions(sim=True, simulated_clock=False,
                                        flight=dataclasses.replace(FLIGHT, link=spec),
                                        duration_s=seconds, pilot=pilot),
                        say=lambda text: None)
        summary = asyncio.run(daemon.run())
        peer.send_signal(signal.SIGTERM)
        peer.wait(timeout=20)
    finally:
        peer.kill()
        peer.wait()
        if peer.stdout is not None:
            peer.stdout.close()
    return daemon, summary, json.loads(log.read_text())


def _embedded(seconds: float, pilot: str) -> dict:
    daemon = Daemon(T38, RunOptions(sim=True, simulated_clock=True, flight=FLIGHT,
                                    duration_s=seconds, pilot=pilot), say=lambda text: None)
    return asyncio.run(daemon.run())


def _every_packet_decodes(log: dict) -> dict[str, int]:
    lib = Library()
    kinds: dict[str, int] = {}
    try:
        for text in log["received"]:
            kind = check_with_library(lib, bytes.fromhex(text))
            kinds[kind] = kinds.get(kind, 0) + 1
    finally:
        lib.close()
    return kinds


def _released(log: dict) -> None:
    """The override was set for the pitch axis only and released on exit, after a
    neutral yoke; and the subscriptions were ended."""
    assert log["overridden"] == [OVERRIDE["elevator"]]
    assert log["drefs"][OVERRIDE["elevator"]] == 0.0 and log["drefs"][YOKE["elevator"]] == 0.0
    assert YOKE["aileron"] not in log["drefs"] and YOKE["rudder"] not in log["drefs"]
    tail = [bytes.fromhex(t) for t in log["received"][-len(SUBSCRIPTIONS):]]
    assert all(p[:4] == b"RREF" and struct.unpack_from("<i", p, 5)[0] == 0 for p in tail)


@pytest.mark.timeout(120)
def test_hands_off_over_ipv6_stays_trimmed_for_10_s(tmp_path: Path) -> None:
    daemon, summary, log = _fly("::1", 11.0, "none", tmp_path / "xp.json")
    assert summary["missed"] <= 5, f"{summary['missed']} frames missed: the machine is loaded"
    loop = daemon.loop
    assert loop is not None
    t = np.asarray(loop.flight_trace.time_s)
    nz = np.asarray(loop.flight_trace.position_m)
    stop = loop.events.first(LoopEventKind.STOP_REQUESTED)
    assert stop is not None
    engaged = (t >= t[0] + 0.5) & (t < stop.t_s)
    assert t[engaged][-1] - t[engaged][0] >= 10.0
    assert float(np.max(np.abs(nz[engaged] - 1.0))) < 0.05
    ac = summary["aircraft"]
    assert ac["link"].startswith("xplane:[::1]:") and ac["packet_rate_hz"] > 30
    assert ac["counters"]["implausible"] == 0 and ac["counters"]["fades"] == 0
    kinds = _every_packet_decodes(log)
    assert kinds["DREF"] > 100 and kinds["RREF"] >= 2 * len(SUBSCRIPTIONS)
    _released(log)


@pytest.mark.timeout(120)
def test_pull_up_gives_the_embedded_stick_force_per_g(tmp_path: Path) -> None:
    _, summary, log = _fly("127.0.0.1", 5.0, "step:20", tmp_path / "xp.json")
    embedded = _embedded(5.0, "step:20")
    ac, emb = summary["aircraft"], embedded["aircraft"]
    assert summary["missed"] <= 5, f"{summary['missed']} frames missed: the machine is loaded"
    assert ac["n_z_peak_g"] > 1.15 and ac["trim"]["source"] == "measured"
    assert ac["trim"]["n_z_g"] == pytest.approx(emb["trim"]["n_z_g"], abs=5e-3)
    assert ac["trim"]["pitch_trim_norm"] == pytest.approx(emb["trim"]["pitch_trim_norm"],
                                                          rel=1e-3)
    assert ac["stick_force_per_g_n"] == pytest.approx(emb["stick_force_per_g_n"], rel=0.05)
    _every_packet_decodes(log)
    _released(log)


@pytest.mark.asyncio
async def test_no_x_plane_is_one_line_naming_where_we_asked() -> None:
    from loader_rt.flight.factory import open_flight_model
    from loader_rt.flight.model import FlightLinkError

    port = _free_port(socket.AF_INET, "127.0.0.1")
    with pytest.raises(FlightLinkError) as info:
        await open_flight_model(FlightConfig(link=f"xplane:127.0.0.1:{port}"), 0.01,
                                wait_s=0.1)
    text = str(info.value)
    assert "\n" not in text and f"from 127.0.0.1 port {port}" in text and "X-Plane RREF" in text
