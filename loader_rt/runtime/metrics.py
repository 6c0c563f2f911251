"""Prometheus metrics of a running daemon or plant: the address, the bus tally, the server.

``--metrics ADDR:PORT`` (``run``, ``plant``; the monitor calls :func:`serve_metrics`
with its own collector) serves the live counters of the process in the Prometheus
text format at ``http://ADDR:PORT/metrics``. What is exported and how it is read
from the frame path's objects is in :mod:`loader_rt.runtime.exporter`.

Where the work happens, and why there
-------------------------------------
A scrape reads the live objects only then (custom collectors), so the frame path
does nothing for the metrics except :class:`BusTally`'s one list increment per
frame sent or received (the bus load has no other source: nothing else counts the
frames and their lengths). Rendering a scrape is ~1-2 ms of Python (prometheus-
client formats ~250 samples), and both places it could run delay a frame:

- prometheus-client's HTTP server *thread* holds the GIL while it renders; a frame
  whose timer fires then waits until the thread blocks or CPython's 5 ms switch
  interval forces a hand-over -- and longer if the OS deschedules the thread
  while it holds the GIL on a loaded machine;
- the frame loop's own *asyncio loop* (what ``run`` and ``plant`` use,
  :func:`serve_metrics_loop`) renders in bursts that start right after a frame
  ends (:class:`FramePace`) and take only the metric families whose measured cost
  fits before the next deadline (at most 0.5 T), so a frame's wake does not wait for a scrape; the live objects
  are read in the loop's own thread, so no read races the frame path.

``tools/bench_metrics.py`` runs both against a run without metrics in the same
process, scraped at 10 Hz from another process, and prints the ratios (README,
measured figures). The thread server (:func:`serve_metrics`) remains for a
process without a frame loop of its own (the monitor).

prometheus-client is imported only when a server starts (it costs ~80 ms of
start-up; ``run`` without ``--metrics`` does not pay it).
"""

from __future__ import annotations

import argparse
import asyncio
import errno
import re
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loader_rt.errors import ConfigError

if TYPE_CHECKING:
    import threading

    from loader_rt.runtime.timing import FrameStats

DEFAULT_HOST = "127.0.0.1"
"""Bound to loopback unless an address is given: metrics name the loaders, their
phases and the bus traffic of a facility; opening them is a deliberate choice."""

_HOST_RE = re.compile(r"^[A-Za-z0-9.\-:]+$")


@dataclass(frozen=True, slots=True)
class MetricsAddress:
    """Where the metrics server listens (``port`` 0: a free port, announced at start)."""

    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"


def parse_metrics_address(text: str, *, flag: str = "--metrics") -> MetricsAddress:
    """``ADDR:PORT``, ``[IPv6]:PORT``, ``:PORT`` or ``PORT`` (the last two: 127.0.0.1).

    Raises
    ------
    ConfigError
        One line naming ``flag`` and what it must be.
    """
    raw = text.strip()
    host, port_text = DEFAULT_HOST, raw
    if raw.startswith("["):  # [::1]:9100
        end = raw.find("]")
        if end < 0 or raw[end + 1:end + 2] != ":":
            raise ConfigError(f"{flag} must be ADDR:PORT, [IPv6]:PORT or PORT, got {text!r}")
        host, port_text = raw[1:end], raw[end + 2:]
    elif ":" in raw:
        head, _, port_text = raw.rpartition(":")
        if ":" in head:
            raise ConfigError(f"{flag}: write an IPv6 address in brackets, [{head}]:PORT, "
                              f"got {text!r}")
        host = head or DEFAULT_HOST
    if not host or not _HOST_RE.match(host):
        raise ConfigError(f"{flag}: bad address {host!r} in {text!r}")
    if not port_text.isdigit():
        raise ConfigError(f"{flag} must end in a port number 0..65535, got {text!r}")
    port = int(port_text)
    if port > 65535:
        raise ConfigError(f"{flag}: port must be 0..65535, got {port}")
    return MetricsAddress(host, port)


def add_metrics_arguments(parser: argparse.ArgumentParser) -> None:
    """``--metrics`` and ``--metrics-instance`` (``run``, ``plant``; the monitor too), as
    :func:`loader_rt.bus.add_bus_arguments` adds the bus arguments to every command."""
    m = parser.add_argument_group("Prometheus metrics")
    m.add_argument("--metrics", default=None, metavar="ADDR:PORT",
                   help="serve Prometheus metrics at http://ADDR:PORT/metrics (':PORT' or "
                        "'PORT': 127.0.0.1; port 0: a free one, announced on stderr)")
    m.add_argument("--metrics-instance", default=None, metavar="NAME",
                   help="the metrics' instance label (default: the --config file's name, "
                        "else the profile's)")


def metrics_options(args: argparse.Namespace, default_instance: str) -> dict[str, Any]:
    """``{"metrics": MetricsAddress, "metrics_instance": str}`` from the parsed arguments
    (empty without ``--metrics``), every value checked (one-line ``ConfigError``).

    The instance defaults to the ``--config`` file's stem (the systemd instance name
    of ``loader-rt@NAME``, unique per unit), else ``default_instance``.
    """
    given = getattr(args, "metrics_instance", None)
    if getattr(args, "metrics", None) is None:
        if given is not None:
            raise ConfigError("--metrics-instance names the metrics: it needs --metrics")
        return {}
    config = getattr(args, "config", None)
    instance = given if given is not None else (
        Path(config).stem if config else default_instance)
    if not instance.strip() or len(instance) > 200 or not instance.isprintable():
        raise ConfigError("--metrics-instance must be a printable name of 1..200 characters, "
                          f"got {instance!r}")
    return {"metrics": parse_metrics_address(args.metrics), "metrics_instance": instance}


class BusTally:
    """Frames the process sends and receives, by data length: the bus load's source.

    The only metrics work on the frame path: one list increment per frame (a
    :data:`~loader_rt.runtime.loop.FrameSink`). The exporter turns the counts into
    frames and bits with :func:`loader_rt.codec.frame_bits` when scraped; it copies
    the lists with ``list()`` (one C call under the GIL, so a copy never sees half
    an update).
    """

    __slots__ = ("rx", "tx")

    def __init__(self) -> None:
        self.rx = [0] * 65
        """Received frames by data length 0..64 (classic CAN uses 0..8)."""
        self.tx = [0] * 65

    def __call__(self, arbitration_id: int, data: bytes, timestamp_s: float,
                 is_rx: bool) -> None:
        (self.rx if is_rx else self.tx)[len(data)] += 1


class MetricsServer:
    """A running metrics HTTP server (prometheus-client's, in a daemon thread)."""

    def __init__(self, httpd: Any, thread: threading.Thread, address: MetricsAddress) -> None:
        self._httpd = httpd
        self._thread = thread
        self.address = address
        """The bound address (the actual port when 0 was asked for)."""

    @property
    def url(self) -> str:
        return f"http://{self.address}/metrics"

    def close(self) -> None:
        """Stop serving and release the port (idempotent)."""
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        httpd.shutdown()
        httpd.server_close()
        self._thread.join(timeout=5.0)


def serve_metrics(address: MetricsAddress, collectors: Iterable[Any], *,
                  process: bool = True, instance: str | None = None) -> MetricsServer:
    """Serve ``collectors`` (prometheus-client ``Collector`` objects) at ``address``.

    Each scrape calls every collector's ``collect()`` in the server's thread. With
    ``process`` the registry also has prometheus-client's process (CPU, memory,
    file descriptors) and garbage-collector collectors, labelled ``instance`` when
    one is given.

    This is what the monitor calls for ``monitor --metrics``: build a collector
    over its live objects (see :mod:`loader_rt.runtime.exporter` for the family
    helpers), then ``server = serve_metrics(address, [collector])`` before the
    view starts and ``server.close()`` when it ends.

    Raises
    ------
    ConfigError
        The address cannot be bound (in use, not local, permission): one line,
        raised before anything is opened by the caller.
    """
    from prometheus_client import CollectorRegistry
    from prometheus_client.exposition import start_http_server

    registry = CollectorRegistry(auto_describe=False)
    for collector in [*collectors, *_extra_collectors(process, instance)]:
        registry.register(collector)
    try:
        httpd, thread = start_http_server(address.port, address.host, registry=registry)
    except OSError as err:
        raise _bind_error(address, err) from err
    port = int(httpd.server_port)
    return MetricsServer(httpd, thread, MetricsAddress(address.host, port))


def _bind_error(address: MetricsAddress, err: OSError) -> ConfigError:
    why = {errno.EADDRINUSE: "address already in use (another daemon or exporter on it?)",
           errno.EADDRNOTAVAIL: "not an address of this host",
           errno.EACCES: "permission denied (ports below 1024 need privileges)"}.get(
               err.errno or 0, err.strerror or str(err))
    return ConfigError(f"--metrics {address}: cannot listen: {why}")


class _Labelled:
    """A collector whose samples all get ``labels`` too (the process metrics, so that
    they carry the daemon's ``instance`` like everything else it exports)."""

    def __init__(self, collector: Any, labels: dict[str, str]) -> None:
        self._collector = collector
        self._labels = labels

    def collect(self) -> Iterator[Any]:
        from prometheus_client.metrics_core import Metric

        for fam in self._collector.collect():
            out = Metric(fam.name, fam.documentation, fam.type, fam.unit)
            for sample in fam.samples:
                out.add_sample(sample.name, {**sample.labels, **self._labels}, sample.value,
                               sample.timestamp, sample.exemplar)
            yield out


def _extra_collectors(process: bool, instance: str | None) -> list[Any]:
    if not process:
        return []
    from prometheus_client import CollectorRegistry, GCCollector, ProcessCollector

    scratch = CollectorRegistry(auto_describe=False)  # the collectors register themselves
    extra = [ProcessCollector(registry=scratch), GCCollector(registry=scratch)]
    if instance is None:
        return extra
    return [_Labelled(c, {"instance": instance}) for c in extra]


class _One:
    """One metric family as a collector (``generate_latest`` formats one at a time)."""

    __slots__ = ("family",)

    def __init__(self, family: Any) -> None:
        self.family = family

    def collect(self) -> list[Any]:
        return [self.family]


_REQUEST_TIMEOUT_S = 5.0
_MAX_WAITS = 4
"""Frames a metric family waits for one with room for it, then it goes after the next."""
_MAX_CONNECTIONS = 8
_CONTENT_TYPE = b"text/plain; version=0.0.4; charset=utf-8"


class FramePace:
    """Where the frames of the loop are, so that a scrape's work goes right after one.

    Parameters
    ----------
    stats
        The frame scheduler's live :class:`~loader_rt.runtime.timing.FrameStats`
        (None before the frames start: the render then runs without pacing).
    period_s
        The frame period T.
    budget
        Fraction of T one burst of rendering may take, right after a frame ends
        (less if the next deadline, predicted from that frame, is nearer: a burst
        ends 0.15 T before it): a metric family is rendered in this burst only if
        its cost at the last scrapes fits in what is left, otherwise after a later
        frame with room for it (at most 4 frames later).
    """

    def __init__(self, stats: Callable[[], FrameStats | None], period_s: float, *,
                 budget: float = 0.5) -> None:
        if not (period_s > 0 and 0 < budget < 1):
            raise ValueError(f"period_s > 0 and 0 < budget < 1, got {period_s!r}, {budget!r}")
        self.stats = stats
        self.period_s = period_s
        self.budget = budget
        self._next_deadline_s: float | None = None

    async def after_frame(self) -> float:
        """Return right after a frame has ended; the result is when this burst ends.

        The first call of a scrape polls the loop (``sleep(0)``: a frame's timer is
        served at the next turn) until the frame count moves, at most three periods;
        later calls sleep until just after the next frame's deadline, predicted from
        the last frame's wake latency and compute time, and poll the rest. A frame
        and this task wake in the same loop turn in that order (the timer's I/O event
        is handled before timers), so the burst starts after the frame, not before.
        """
        stats = self.stats()
        period = self.period_s
        if stats is None:
            await asyncio.sleep(0)
            self._next_deadline_s = None
            return time.monotonic() + self.budget * period
        frames = stats.frames
        now = time.monotonic()
        if self._next_deadline_s is not None and self._next_deadline_s > now:
            await asyncio.sleep(self._next_deadline_s + 0.1 * period - now)
        give_up = time.monotonic() + 3 * period
        while stats.frames == frames and time.monotonic() < give_up:
            await asyncio.sleep(0)
        now = time.monotonic()
        # the frame that just ended began at its deadline plus its wake latency
        deadline = now - stats.last_compute_s - stats.last_wake_latency_s
        self._next_deadline_s = deadline + period
        # this burst: what is left before the next deadline (less a margin), at most
        # budget * T (the loop has other work: the bus, a simulated loader ...)
        return min(now + self.budget * period, self._next_deadline_s - 0.15 * period)

    def reset(self) -> None:
        """A new scrape: the grid is found again (frames may have been missed since)."""
        self._next_deadline_s = None


class LoopMetricsServer:
    """The metrics HTTP server on the frame loop's own asyncio event loop.

    A scrape is rendered in the loop *between frames*: with a :class:`FramePace`, in
    bursts that start right after a frame ends and hold only the metric families
    whose cost (measured at the previous scrapes) fits in ``budget * T``, so a
    frame's wake does not wait for a scrape; without one, one metric family per
    loop turn (``await asyncio.sleep(0)`` between families). Either way no frame
    ever waits for another thread's hold on the GIL (see the module docstring), and
    the live objects are read in the loop's own thread: no reads race the frame
    path. Use :func:`serve_metrics_loop` to start it.
    """

    def __init__(self, collectors: Sequence[Any], address: MetricsAddress,
                 pace: FramePace | None = None) -> None:
        self._collectors = list(collectors)
        self._pace = pace
        self._costs: list[float] = []
        """Render time of each family at the last scrapes (seconds, by position)."""
        self.address = address
        """The bound address (the actual port when 0 was asked for)."""
        self._server: asyncio.Server | None = None
        self._handlers: dict[asyncio.Task[None], asyncio.StreamWriter] = {}
        self._closing = False
        self._render_lock = asyncio.Lock()
        self.scrapes = 0
        self.render_errors = 0

    @property
    def url(self) -> str:
        return f"http://{self.address}/metrics"

    async def _start(self, requested: MetricsAddress) -> None:
        try:
            self._server = await asyncio.start_server(
                self._handle, requested.host, requested.port, limit=16384)
        except OSError as err:
            raise _bind_error(requested, err) from err
        port = int(self._server.sockets[0].getsockname()[1])
        self.address = MetricsAddress(requested.host, port)

    async def render(self) -> bytes:
        """The exposition text, rendered between frames (see the class docstring)."""
        from prometheus_client.exposition import generate_latest

        parts: list[bytes] = []
        pace, costs = self._pace, self._costs
        async with self._render_lock:  # one scrape at a time (an HA pair of scrapers)
            burst_end = 0.0
            if pace is not None:
                pace.reset()
                burst_end = await pace.after_frame()
            i = 0
            for collector in self._collectors:
                families = iter(collector.collect())
                while True:
                    if self._closing:
                        raise ConnectionAbortedError("the metrics server is closing")
                    if pace is None:
                        await asyncio.sleep(0)  # a due frame runs now, not after the scrape
                    else:
                        est = costs[i] if i < len(costs) else 0.0
                        for _ in range(_MAX_WAITS):  # would not fit: after a later frame
                            if time.monotonic() + est <= burst_end:
                                break
                            burst_end = await pace.after_frame()
                    t0 = time.monotonic()
                    family = next(families, None)  # the collector reads the live objects
                    if family is None:
                        break
                    parts.append(generate_latest(_One(family)))
                    cost = time.monotonic() - t0
                    # the next scrape's estimate of this family: its cost, forgotten slowly
                    if i < len(costs):
                        costs[i] = max(cost, 0.8 * costs[i])
                    else:
                        costs.append(cost)
                    i += 1
        return b"".join(parts)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers[task] = writer
        try:
            if len(self._handlers) > _MAX_CONNECTIONS or self._closing:
                return  # closed at once: a scraper retries, a flood costs nothing
            async with asyncio.timeout(_REQUEST_TIMEOUT_S):
                request = await reader.readline()
                while await reader.readline() not in (b"\r\n", b"\n", b""):
                    pass  # the headers: nothing in them changes the answer
                writer.write(await self._respond(request))
                await writer.drain()
        except (OSError, TimeoutError, ValueError, asyncio.IncompleteReadError):
            pass  # a client that went away, stalled, or sent an overlong line
        finally:
            writer.close()
            if task is not None:
                self._handlers.pop(task, None)

    async def _respond(self, request: bytes) -> bytes:
        parts = request.split()
        if len(parts) < 2 or parts[0] not in (b"GET", b"HEAD"):
            return _reply(b"405 Method Not Allowed", b"GET /metrics\n")
        if parts[1].split(b"?", 1)[0] not in (b"/metrics", b"/"):
            return _reply(b"404 Not Found", b"metrics are at /metrics\n")
        try:
            body = await self.render()
        except Exception as err:  # a collector's bug must cost a scrape, never the daemon
            self.render_errors += 1
            return _reply(b"500 Internal Server Error", f"{type(err).__name__}: {err}\n".encode())
        self.scrapes += 1
        return _reply(b"200 OK", body if parts[0] == b"GET" else b"", _CONTENT_TYPE,
                      length=len(body))

    async def aclose(self) -> None:
        """Stop listening, end the requests in flight, release the port (idempotent)."""
        server, self._server = self._server, None
        if server is None:
            return
        self._closing = True
        server.close()
        # no task.cancel(): Python 3.11's streams log a cancelled connection task as an
        # error. Aborting the transport ends a read or write in flight (an OSError the
        # handler expects), the closing flag a render at its next family.
        handlers = dict(self._handlers)
        for writer in handlers.values():
            writer.transport.abort()
        if handlers:
            await asyncio.wait(handlers, timeout=_REQUEST_TIMEOUT_S)
        await server.wait_closed()


def _reply(status: bytes, body: bytes, content_type: bytes = b"text/plain; charset=utf-8",
           *, length: int | None = None) -> bytes:
    head = (b"HTTP/1.1 " + status + b"\r\nContent-Type: " + content_type
            + b"\r\nContent-Length: " + str(len(body) if length is None else length).encode()
            + b"\r\nConnection: close\r\n\r\n")
    return head + body


async def serve_metrics_loop(address: MetricsAddress, collectors: Iterable[Any], *,
                             pace: FramePace | None = None, process: bool = True,
                             instance: str | None = None) -> LoopMetricsServer:
    """Serve ``collectors`` at ``address`` from the running asyncio loop (the daemon's and
    the plant's choice: see :class:`LoopMetricsServer`). With ``process``, also
    prometheus-client's process and garbage-collector collectors (labelled
    ``instance`` when one is given).

    Raises
    ------
    ConfigError
        The address cannot be bound (in use, not local, permission): one line,
        raised before anything is opened by the caller.
    """
    server = LoopMetricsServer([*collectors, *_extra_collectors(process, instance)], address,
                               pace)
    await server._start(address)
    return server


__all__ = ["DEFAULT_HOST", "BusTally", "FramePace", "LoopMetricsServer", "MetricsAddress", "MetricsServer",
           "add_metrics_arguments", "metrics_options", "parse_metrics_address", "serve_metrics",
           "serve_metrics_loop"]
