"""External simulator over UDP: FlightGear native FDM in, native controls out.

``await UdpFlightModel.open(config, period_s)`` opens one asyncio datagram
endpoint on the frame loop's event loop (no extra threads or processes):

- it **listens** on ``FDM_PORT`` for FGNetFDM v24 packets from the simulator
  (FlightGear ``--native-fdm=socket,out,...`` or JSBSim's ``FLIGHTGEAR``
  output). Each datagram is decoded in the endpoint's callback, between
  frames; only datagrams from ``HOST`` are used;
- each frame :meth:`UdpFlightModel.step` (synchronous, non-blocking) sends
  an FGNetCtrls v27 packet with the surface commands made from the stick to
  ``HOST:CTRLS_PORT`` and returns the newest state received.

Faults never raise on the frame path; they are counted (:meth:`counters`):
``short``/``oversize``/``version``/``nonfinite`` datagrams are rejected,
``foreign`` ones (another source address) ignored; controls that cannot
leave (socket backlog) are dropped, ``send_dropped``; a frame without fresh
data holds the last state and, after ``stale_after_frames``, marks it
``stale`` (``stale_frames`` counts those frames). After ``fade_after_s``
without data the state's ``feel_blend`` fades smoothly to 0 (the profile's
static feel) and back to 1 when data returns (``loader_rt.flight.fade``).
Pitch trim belongs to the loader side (the trim switch is on the stick
grip): the link adopts the simulator's own trim once, latched from the
newest packet when ``latch_after_packets`` valid packets have arrived (the
first packets may predate the simulator's trim: JSBSim sends one from its
initial condition before trimming), and sends it in every controls packet
from then on; :attr:`UdpFlightModel.pitch_trim_norm` moves it. Nothing is
sent before the latch. Echoing the received trim instead would make a
feedback loop that freezes whatever trim the first packet carried.

The listening address is ``HOST`` itself when it is a loopback address, else
all interfaces (a simulator on another host sends to us).

Dynamic pressure: FGNetFDM has none; it is computed from ``vcas`` and
altitude in an ISA atmosphere (``loader_rt.flight.atmosphere``).
"""

from __future__ import annotations

import asyncio
import collections
import errno
import ipaddress
import math
from collections.abc import Callable
from typing import Any

from loader_rt.errors import ConfigError
from loader_rt.flight.atmosphere import dynamic_pressure_from_cas_pa
from loader_rt.flight.config import FlightConfig, LinkSpec
from loader_rt.flight.fade import FadeParams, LinkHealth, health_step
from loader_rt.flight.fgnet import CtrlsBuilder, FdmSample, Reject, decode_fdm
from loader_rt.flight.model import Controls, FlightLinkError, FlightState

MAX_SEND_BACKLOG_BYTES = 16 * 744
"""Controls are dropped (and counted) rather than queued behind a blocked socket:
a stale controls packet is worse than none, and the buffer stays bounded."""


class _FdmEndpoint(asyncio.DatagramProtocol):
    """Decodes every datagram as it arrives; keeps only the newest sample."""

    def __init__(self, host: str, clock: Callable[[], float]) -> None:
        self.host = host
        self.clock = clock
        self.counts: collections.Counter[str] = collections.Counter()
        self.latest: FdmSample | None = None
        self.latest_at_s = 0.0
        self.first_at_s: float | None = None
        self.fresh = False
        self.arrived = asyncio.Event()
        self.closed = asyncio.Event()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.counts["datagrams"] += 1
        self.arrived.set()
        if not addr or addr[0] != self.host:
            self.counts["foreign"] += 1
            return
        result = decode_fdm(data)
        if isinstance(result, Reject):
            self.counts[result.value] += 1
            return
        now = self.clock()
        self.counts["packets"] += 1
        if self.first_at_s is None:
            self.first_at_s = now
        self.latest = result
        self.latest_at_s = now
        self.fresh = True

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed.set()

    def error_received(self, exc: Exception) -> None:
        # e.g. ICMP port unreachable after the simulator went away
        self.counts["socket_errors"] += 1


class UdpFlightModel:
    """The flight model behind a FlightGear-native UDP link (see module doc).

    Build it with :meth:`open`; it implements :class:`~loader_rt.flight.model.FlightModel`.
    """

    def __init__(self, config: FlightConfig, spec: LinkSpec, period_s: float,
                 transport: asyncio.DatagramTransport, endpoint: _FdmEndpoint,
                 *, latch_after_packets: int = 8) -> None:
        self.config = config
        self.spec = spec
        self._period_s = period_s
        self._transport = transport
        self._endpoint = endpoint
        # asyncio's datagram transports have it; typeshed's DatagramTransport does not say so
        self._backlog: Callable[[], int] = getattr(transport, "get_write_buffer_size", lambda: 0)
        self._peer = (spec.host, spec.ctrls_port)
        self._builder = CtrlsBuilder()
        self._latch_after = max(1, latch_after_packets)
        self._trim: float | None = None
        self._fade = FadeParams(period_s, config.stale_after_frames, config.fade_after_s,
                                config.fade_s)
        # nothing received yet: fully faded out, and stale
        self._health = LinkHealth(frames_since_data=config.stale_after_frames, ramp=0.0,
                                  stale=True)
        self._counts: collections.Counter[str] = collections.Counter()
        self._gap_over = False
        self._state = FlightState(
            time_s=0.0, n_z_g=1.0, dynamic_pressure_pa=0.0, calibrated_airspeed_m_per_s=0.0,
            pitch_trim_norm=0.0, on_ground=False, stale=True, feel_blend=0.0,
        )

    @classmethod
    async def open(cls, config: FlightConfig, period_s: float, *,
                   latch_after_packets: int = 8) -> UdpFlightModel:
        """Open the endpoint of ``config.link``; ``FlightLinkError`` (one line) if the
        port cannot be bound, ``ConfigError`` if the link is not an external one."""
        spec = config.link_spec
        if spec is None:
            raise ConfigError("flight.link is 'embedded': no UDP link to open")
        loop = asyncio.get_running_loop()
        listen = spec.host if ipaddress.IPv4Address(spec.host).is_loopback else "0.0.0.0"
        endpoint = _FdmEndpoint(spec.host, loop.time)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: endpoint, local_addr=(listen, spec.fdm_port))
        except OSError as err:
            why = "address already in use" if err.errno == errno.EADDRINUSE else (
                err.strerror or str(err))
            raise FlightLinkError(
                f"flight link {spec}: cannot listen on UDP {listen}:{spec.fdm_port}: {why}"
            ) from None
        return cls(config, spec, period_s, transport, endpoint,
                   latch_after_packets=latch_after_packets)

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def state(self) -> FlightState:
        return self._state

    @property
    def pitch_trim_norm(self) -> float | None:
        """Pitch trim the link sends (``None`` until latched from the simulator)."""
        return self._trim

    @pitch_trim_norm.setter
    def pitch_trim_norm(self, value: float) -> None:
        if math.isfinite(value):
            self._trim = max(-1.0, min(1.0, value))

    @property
    def health(self) -> LinkHealth:
        return self._health

    async def wait_for_packets(self, count: int = 1, timeout_s: float = 5.0) -> None:
        """Wait until ``count`` valid FDM packets have arrived in all (start-up:
        before engaging); ``FlightLinkError`` after ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                while self._endpoint.counts["packets"] < count:
                    self._endpoint.arrived.clear()
                    await self._endpoint.arrived.wait()
        except TimeoutError:
            raise FlightLinkError(
                f"flight link {self.spec}: no FGNetFDM data on UDP port {self.spec.fdm_port} "
                f"within {timeout_s:g} s ({self._endpoint.counts['datagrams']} datagrams seen)"
            ) from None

    def step(self, controls: Controls) -> FlightState:
        """Send this frame's controls; return the newest state (held when stale)."""
        ep = self._endpoint
        now = ep.clock()
        s = ep.latest
        if s is None:  # nothing received yet: static feel, nothing sent
            self._counts["stale_frames"] += 1
            self._state = FlightState(
                time_s=now, n_z_g=1.0, dynamic_pressure_pa=0.0,
                calibrated_airspeed_m_per_s=0.0, pitch_trim_norm=0.0, on_ground=False,
                age_s=0.0, stale=True, feel_blend=0.0,
            )
            return self._state
        fresh, ep.fresh = ep.fresh, False
        self._health = h = health_step(self._fade, self._health, fresh)
        if h.stale:
            self._counts["stale_frames"] += 1
        gap_over = h.frames_since_data * self._period_s > self._fade.fade_after_s
        if gap_over and not self._gap_over:
            self._counts["fades"] += 1
        self._gap_over = gap_over
        self._state = FlightState(
            time_s=ep.latest_at_s,
            n_z_g=s.n_z_g,
            dynamic_pressure_pa=dynamic_pressure_from_cas_pa(
                s.calibrated_airspeed_m_per_s, s.altitude_m),
            calibrated_airspeed_m_per_s=s.calibrated_airspeed_m_per_s,
            pitch_trim_norm=s.pitch_trim_norm,
            on_ground=s.on_ground,
            elevator_norm=s.elevator_norm,
            altitude_m=s.altitude_m,
            age_s=max(0.0, now - ep.latest_at_s),
            stale=h.stale,
            feel_blend=h.blend,
        )
        if self._trim is None and ep.counts["packets"] >= self._latch_after:
            self._trim = s.pitch_trim_norm
        if self._trim is not None:
            self._send(controls, self._trim)
        return self._state

    def _send(self, controls: Controls, pitch_trim_norm: float) -> None:
        cmd = {"aileron": 0.0, "elevator": 0.0, "rudder": 0.0}
        for m in self.config.axes:
            ci = controls.axes.get(m.axis)
            if ci is not None:
                cmd[m.control] = m.command_norm(ci.position_m)
        packet = self._builder.build(elevator_trim=pitch_trim_norm, **cmd)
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
        """Mean rate of valid FDM packets from the first to the newest."""
        ep = self._endpoint
        n = ep.counts["packets"]
        if n < 2 or ep.first_at_s is None or ep.latest_at_s <= ep.first_at_s:
            return 0.0
        return (n - 1) / (ep.latest_at_s - ep.first_at_s)

    def counters(self) -> dict[str, int]:
        out = {k: 0 for k in ("packets", "datagrams", "short", "oversize", "version",
                              "nonfinite", "foreign", "socket_errors")}
        out.update(self._endpoint.counts)
        for k in ("stale_frames", "fades", "sent", "send_errors", "send_dropped"):
            out[k] = self._counts[k]
        return out

    def close(self) -> None:
        """Close the endpoint (idempotent; the socket goes on the next loop iteration)."""
        if not self._transport.is_closing():
            self._transport.close()

    async def wait_closed(self) -> None:
        """Wait until the socket is really closed and its port free again."""
        await self._endpoint.closed.wait()
