"""External simulator over UDP: FlightGear (``fg:``) or X-Plane (``xplane:``).

``await UdpFlightModel.open(config, period_s)`` resolves ``HOST`` (an IPv4 or
IPv6 address or a host name; a name with both prefers IPv4), opens one
asyncio datagram endpoint on the frame loop's event loop (no extra threads)
and speaks the link's wire format:

- ``fg:HOST:FDM_PORT:CTRLS_PORT`` (``loader_rt.flight.flightgear``): listens
  on ``FDM_PORT`` for FGNetFDM v24/v25 packets (FlightGear
  ``--native-fdm=socket,out,...`` or JSBSim's ``FLIGHTGEAR`` output) and sends
  the generic-protocol controls record to ``HOST:CTRLS_PORT``;
- ``xplane:HOST:PORT`` (``loader_rt.flight.xplane``): from an ephemeral local
  port, subscribes with RREF and writes the yoke with DREF at ``HOST:PORT``.

Each datagram is decoded in the endpoint's callback, between frames; only
datagrams from ``HOST`` are used (others are counted ``foreign``). Everything
else (plausibility, hold/fade, trim, events, counters) is the wire-independent
:class:`~loader_rt.flight.link.LinkCore`. Each frame :meth:`UdpFlightModel.step`
(synchronous, non-blocking) sends the controls made from the stick and returns
the newest state:

- controls go out once data has arrived, only for the surfaces the profile
  owns, and the trim only when it owns trim (adopted from the simulator's
  settled trim, again after a restart); when the link starts to fade the
  neutral controls go out once and nothing more until data is back; on
  :meth:`close` neutral controls once more (X-Plane: the joystick overrides
  released and the subscriptions ended);
- controls that cannot leave (socket backlog) are dropped, ``send_dropped``.

The listening address is the loopback address itself when ``HOST`` is one,
else every interface of its family (a simulator on another host sends to us).
"""

from __future__ import annotations

import asyncio
import collections
import errno
import ipaddress
import math
import socket
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from loader_rt.errors import ConfigError
from loader_rt.flight.config import FlightConfig, LinkSpec
from loader_rt.flight.fade import LinkHealth
from loader_rt.flight.flightgear import FlightGearWire
from loader_rt.flight.link import (
    HANDS_OFF_NORM,
    LinkCore,
    LinkEvent,
    LinkSample,
    LinkState,
    WireReject,
)
from loader_rt.flight.model import Controls, FlightLinkError, FlightState
from loader_rt.flight.xplane import XPlaneWire

MAX_SEND_BACKLOG_BYTES = 16 * 1024
"""Controls are dropped (and counted) rather than queued behind a blocked socket:
a stale controls packet is worse than none, and the buffer stays bounded."""

RESUBSCRIBE_AFTER_S = 1.0
"""Silence after which the wire's start packets go out again (X-Plane forgets its
RREF subscriptions when it restarts), at most once per this interval."""


class Wire(Protocol):
    """A link's wire format (``FlightGearWire``, ``XPlaneWire``)."""

    data_name: str

    def decode(self, data: bytes) -> LinkSample | WireReject | None: ...
    def start(self) -> list[bytes]: ...
    def controls(self, surfaces: Mapping[str, float], trim_norm: float | None
                 ) -> list[bytes]: ...
    def neutral(self, trim_norm: float | None) -> list[bytes]: ...
    def stop(self, trim_norm: float | None) -> list[bytes]: ...


def wire_for(config: FlightConfig, spec: LinkSpec) -> Wire:
    return XPlaneWire(config) if spec.scheme == "xplane" else FlightGearWire(config)


class _Endpoint(asyncio.DatagramProtocol):
    """Decodes every datagram as it arrives into the link core."""

    def __init__(self, peer: str, wire: Wire, core: LinkCore,
                 clock: Callable[[], float]) -> None:
        self.peer = peer
        self.wire = wire
        self.core = core
        self.clock = clock
        self.counts: collections.Counter[str] = collections.Counter()
        self.arrived = asyncio.Event()
        self.closed = asyncio.Event()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.counts["datagrams"] += 1
        self.arrived.set()
        if not addr or addr[0] != self.peer:
            self.counts["foreign"] += 1
            return
        result = self.wire.decode(data)
        if result is None:
            self.counts["partial"] += 1
            return
        self.core.receive(result, self.clock())

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed.set()

    def error_received(self, exc: Exception) -> None:
        # e.g. ICMP port unreachable after the simulator went away
        self.counts["socket_errors"] += 1


async def resolve(spec: LinkSpec) -> tuple[int, str]:
    """``(family, address)`` of the link's host; a one-line ``FlightLinkError`` if it
    does not resolve."""
    loop = asyncio.get_running_loop()
    try:
        infos = await loop.getaddrinfo(spec.host, spec.send_port, type=socket.SOCK_DGRAM)
    except OSError as err:
        raise FlightLinkError(f"flight link {spec}: cannot resolve host {spec.host!r}: "
                              f"{err.strerror or err}") from None
    infos.sort(key=lambda i: i[0] != socket.AF_INET)  # a name with both: IPv4 first
    family, _, _, _, sockaddr = infos[0]
    return family, str(sockaddr[0])


class UdpFlightModel:
    """The flight model behind an ``fg:`` or ``xplane:`` link (see module doc).

    Build it with :meth:`open`; it implements :class:`~loader_rt.flight.model.FlightModel`.
    """

    def __init__(self, config: FlightConfig, spec: LinkSpec, period_s: float,
                 transport: asyncio.DatagramTransport, endpoint: _Endpoint,
                 peer: tuple[Any, ...]) -> None:
        self.config = config
        self.spec = spec
        self._period_s = period_s
        self._transport = transport
        self._endpoint = endpoint
        self.core = endpoint.core
        self.wire = endpoint.wire
        # asyncio's datagram transports have it; typeshed's DatagramTransport does not say so
        self._backlog: Callable[[], int] = getattr(transport, "get_write_buffer_size", lambda: 0)
        self._peer = peer
        self._counts: collections.Counter[str] = collections.Counter()
        self._trim: float | None = None
        self._trim_from: float | None = None
        """The simulator's settled trim the owned trim was adopted from."""
        self._started_at_s = endpoint.clock()
        self._send(self.wire.start())

    @classmethod
    async def open(cls, config: FlightConfig, period_s: float) -> UdpFlightModel:
        """Open the endpoint of ``config.link``; ``FlightLinkError`` (one line) if the
        host does not resolve or the port cannot be bound, ``ConfigError`` if the
        link is not an external one."""
        spec = config.link_spec
        if spec is None:
            raise ConfigError("flight.link is 'embedded': no UDP link to open")
        family, address = await resolve(spec)
        loop = asyncio.get_running_loop()
        if ipaddress.ip_address(address).is_loopback:
            listen = address
        else:
            listen = "::" if family == socket.AF_INET6 else "0.0.0.0"
        core = LinkCore(config, period_s, name=str(spec))
        wire = wire_for(config, spec)
        endpoint = _Endpoint(address, wire, core, loop.time)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: endpoint, local_addr=(listen, spec.listen_port), family=family)
        except OSError as err:
            why = "address already in use" if err.errno == errno.EADDRINUSE else (
                err.strerror or str(err))
            raise FlightLinkError(
                f"flight link {spec}: cannot listen on UDP {listen} port {spec.listen_port}: "
                f"{why}") from None
        return cls(config, spec, period_s, transport, endpoint, (address, spec.send_port))

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def state(self) -> FlightState:
        return self.core.flight_state

    @property
    def health(self) -> LinkHealth:
        return self.core.health

    @property
    def link_state(self) -> LinkState:
        return self.core.state

    @property
    def trim_state(self) -> FlightState | None:
        return self.core.trim_state

    @property
    def pitch_trim_norm(self) -> float | None:
        """The pitch trim the link writes (owned trim only; ``None``: not adopted yet)."""
        return self._trim

    @pitch_trim_norm.setter
    def pitch_trim_norm(self, value: float) -> None:
        if self.config.owns_trim and math.isfinite(value):
            self._trim = max(-1.0, min(1.0, value))

    @property
    def local_port(self) -> int:
        """The UDP port we receive on (X-Plane: the ephemeral one)."""
        return int(self._transport.get_extra_info("sockname")[1])

    def age_s(self, now_s: float | None = None) -> float | None:
        """Age of the newest good packet on the event loop's clock (``None``: none yet)."""
        if self.core.latest is None:
            return None
        return max(0.0, (now_s if now_s is not None else self._endpoint.clock())
                   - self.core.latest_at_s)

    async def wait_for_packets(self, count: int = 1, timeout_s: float = 5.0) -> None:
        """Wait until ``count`` good packets have arrived in all (start-up: before
        engaging); a one-line ``FlightLinkError`` after ``timeout_s`` that says what
        did arrive (versions we do not read, rejects, foreign senders)."""
        try:
            async with asyncio.timeout(timeout_s):
                while self.core.counts["packets"] < count:
                    self._endpoint.arrived.clear()
                    await self._endpoint.arrived.wait()
        except TimeoutError:
            where = (f"answering our subscriptions from {self.spec.host} port "
                     f"{self.spec.send_port}" if self.spec.scheme == "xplane" else
                     f"on UDP port {self.local_port}")
            raise FlightLinkError(
                f"flight link {self.spec}: no {self.wire.data_name} data {where} within "
                f"{timeout_s:g} s ({self._seen()})") from None

    def check_trim_ownership(self) -> None:
        """``flight.owns_trim`` needs the simulator's own trim to start from: a one-line
        ``FlightLinkError`` (before anything engages) when it settled without one."""
        trim = self.core.trim.pitch_trim_norm
        if self.config.owns_trim and self.core.trim.n_z_g is not None and (
                trim is None or not math.isfinite(trim)):
            raise FlightLinkError(
                f"flight link {self.spec}: flight.owns_trim, but the simulator does not report "
                f"its pitch trim ({self.wire.data_name} from FlightGear carries none: only "
                "JSBSim's FLIGHTGEAR output does); leave the trim to the simulator")

    async def wait_for_trim(self, timeout_s: float = 3.0) -> bool:
        """Wait until the trimmed condition is measured (the simulator steady, hands
        off: ``LinkCore``'s trim tracker); False after ``timeout_s`` (a simulator
        manoeuvring at start: measured later, when it is steady hands off)."""
        try:
            async with asyncio.timeout(timeout_s):
                while self.core.trim.n_z_g is None:
                    self._endpoint.arrived.clear()
                    await self._endpoint.arrived.wait()
        except TimeoutError:
            return False
        return True

    def _seen(self) -> str:
        ep, core = self._endpoint.counts, self.core
        parts = [f"{ep['datagrams']} datagrams seen"]
        if core.versions:
            versions = ", ".join(f"v{v}" for v in sorted(core.versions))
            parts.append(f"{sum(core.versions.values())} of version {versions}, which this "
                         f"link does not read")
        for kind in ("short", "oversize", "nonfinite", "malformed", "implausible"):
            if core.counts[kind]:
                parts.append(f"{core.counts[kind]} {kind}")
        if ep["foreign"]:
            parts.append(f"{ep['foreign']} from another address than {self.spec.host}")
        return "; ".join(parts)

    def step(self, controls: Controls) -> FlightState:
        """Send this frame's controls; return the newest state (held when stale)."""
        core = self.core
        now = self._endpoint.clock()
        state = core.frame(now)
        self._follow_trim()
        if core.neutral_due:
            core.neutral_due = False
            self._send(self.wire.neutral(self._trim))
        elif core.sending:
            surfaces: dict[str, float] = {}
            for m in self.config.axes:
                ci = controls.axes.get(m.axis)
                surfaces[m.control] = m.command_norm(ci.position_m) if ci is not None else 0.0
            core.hands_off = abs(surfaces.get("elevator", 0.0)) <= HANDS_OFF_NORM
            if not self.config.owns_trim or self._trim is not None:
                self._send(self.wire.controls(surfaces, self._trim))
        silent_s = now - (core.latest_at_s if core.latest is not None else self._started_at_s)
        if silent_s > RESUBSCRIBE_AFTER_S and now - self._started_at_s > RESUBSCRIBE_AFTER_S:
            self._started_at_s = now
            self._send(self.wire.start())
        return state

    def _follow_trim(self) -> None:
        """Owned trim: adopt the simulator's settled trim (again after a restart)."""
        if not self.config.owns_trim:
            return
        tracker = self.core.trim
        if tracker.n_z_g is None:
            if self._trim_from is not None:  # measuring again: hold nothing meanwhile
                self._trim = self._trim_from = None
            return
        trim = tracker.pitch_trim_norm
        if self._trim_from is None and trim is not None and math.isfinite(trim):
            self._trim = self._trim_from = trim

    def _send(self, packets: list[bytes]) -> None:
        for packet in packets:
            if self._transport.is_closing():
                self._counts["send_errors"] += 1
                return
            if self._backlog() > MAX_SEND_BACKLOG_BYTES:
                self._counts["send_dropped"] += 1
                return
            try:
                self._transport.sendto(packet, self._peer)
                self._counts["sent"] += 1
            except OSError:
                self._counts["send_errors"] += 1

    @property
    def packet_rate_hz(self) -> float:
        """Mean rate of good packets from the first to the newest."""
        return self.core.packet_rate_hz

    def counters(self) -> dict[str, int]:
        out = self.core.counters()
        for k in ("datagrams", "foreign", "socket_errors", "partial"):
            out[k] = self._endpoint.counts[k]
        for k in ("sent", "send_errors", "send_dropped"):
            out[k] = self._counts[k]
        return out

    def take_events(self) -> list[LinkEvent]:
        return self.core.take_events()

    def close(self) -> None:
        """Neutral controls once (X-Plane: overrides released, subscriptions ended),
        then close the endpoint (idempotent; the socket goes on the next loop
        iteration)."""
        if not self._transport.is_closing():
            if self._counts["sent"] or self.spec.scheme == "xplane":
                self._send(self.wire.stop(self._trim))
            self._transport.close()

    async def wait_closed(self) -> None:
        """Wait until the socket is really closed and its port free again."""
        await self._endpoint.closed.wait()
