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
  fits before the next deadline (at most 0.5 T), so a frame's wake does not wait
  for a scrape; the live objects are read in the loop's own thread, so no read
  races the frame path.

Either way the exposition is *rendered at most once every* ``--metrics-cache-ms``
(default 1 s) and every scrape in between is answered from the cached bytes: the
scrape rate no longer sets the render rate. ``run`` and ``plant`` serve their sockets
from a thread of their own that never renders (:mod:`loader_rt.runtime.metrics_http`:
a 100 Hz scraper costs the frame loop one render a second and nothing per request).

``tools/bench_metrics.py`` runs the daemon scraped at 100 Hz beside runs without a
scraper and prints the ratios (README, measured figures). The thread server
(:func:`serve_metrics`) remains for a process without a frame loop of its own (the
monitor).

prometheus-client is imported only when a server starts (it costs ~80 ms of
start-up; ``run`` without ``--metrics`` does not pay it).
"""

from __future__ import annotations

import argparse
import asyncio
import errno
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loader_rt.errors import ConfigError
from loader_rt.runtime.metrics_http import Answer, HttpThread, Reply, listen

if TYPE_CHECKING:
    from loader_rt.runtime.timing import FrameStats

DEFAULT_HOST = "127.0.0.1"
"""Bound to loopback unless an address is given: metrics name the loaders, their
phases and the bus traffic of a facility; opening them is a deliberate choice."""

LABEL = "loader"
"""The label naming the exporting process in every series (``loader_rt.runtime.exporter``)."""

DEFAULT_CACHE_S = 1.0
"""An exposition is rendered at most this often (``--metrics-cache-ms``): a scraper at
any rate then costs one render per second (Prometheus at the example's 5 s interval
still gets a fresh one at every scrape)."""
MAX_CACHE_S = 60.0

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
    """``--metrics``, ``--metrics-name`` and ``--metrics-cache-ms`` (``run``, ``plant``, the
    monitor), as :func:`loader_rt.bus.add_bus_arguments` adds the bus arguments."""
    m = parser.add_argument_group("Prometheus metrics")
    m.add_argument("--metrics", default=None, metavar="ADDR:PORT",
                   help="serve Prometheus metrics at http://ADDR:PORT/metrics (':PORT' or "
                        "'PORT': 127.0.0.1; port 0: a free one, announced on stderr)")
    m.add_argument("--metrics-name", "--metrics-instance", dest="metrics_name", default=None,
                   metavar="NAME",
                   help="the metrics' loader label (default: the --config file's name, "
                        "else the profile's; instance and job are the scraper's)")
    m.add_argument("--metrics-cache-ms", type=float, default=None, metavar="MS",
                   help=f"render the exposition at most once per MS, scrapes in between get "
                        f"the cached one (default {DEFAULT_CACHE_S * 1e3:g}; 0: every scrape)")


def metrics_options(args: argparse.Namespace, default_name: str) -> dict[str, Any]:
    """``{"metrics": MetricsAddress, "metrics_name": str, "metrics_cache_s": float}`` from
    the parsed arguments (empty without ``--metrics``), every value checked (one-line
    ``ConfigError``).

    The name defaults to the ``--config`` file's stem (the systemd instance name
    of ``loader-rt@NAME``, unique per unit), else ``default_name``.
    """
    given = getattr(args, "metrics_name", None)
    cache_ms = getattr(args, "metrics_cache_ms", None)
    if getattr(args, "metrics", None) is None:
        if given is not None or cache_ms is not None:
            raise ConfigError("--metrics-name and --metrics-cache-ms shape the metrics: "
                              "they need --metrics")
        return {}
    config = getattr(args, "config", None)
    name = given if given is not None else (Path(config).stem if config else default_name)
    if not name.strip() or len(name) > 200 or not name.isprintable():
        raise ConfigError("--metrics-name must be a printable name of 1..200 characters, "
                          f"got {name!r}")
    cache_s = DEFAULT_CACHE_S if cache_ms is None else cache_ms / 1e3
    if not (math.isfinite(cache_s) and 0 <= cache_s <= MAX_CACHE_S):
        raise ConfigError(f"--metrics-cache-ms must be 0..{MAX_CACHE_S * 1e3:g}, got "
                          f"{cache_ms!r}")
    return {"metrics": parse_metrics_address(args.metrics), "metrics_name": name,
            "metrics_cache_s": cache_s}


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
                 is_rx: bool, /, remote_dlc: int | None = None, fd: bool = False,
                 extended: bool = False) -> None:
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


class CachedCollectors:
    """``collectors`` read at most once every ``cache_s`` (thread-safe): what a scrape of
    the thread server gets in between is the families of the last read."""

    def __init__(self, collectors: Sequence[Any], cache_s: float = DEFAULT_CACHE_S, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._collectors = list(collectors)
        self.cache_s = cache_s
        self._clock = clock
        self._lock = threading.Lock()
        self._families: list[Any] = []
        self._read_at = -math.inf
        self.reads = 0

    def collect(self) -> list[Any]:
        with self._lock:  # concurrent scrapes share one read
            now = self._clock()
            if self.reads == 0 or now - self._read_at >= self.cache_s:
                self._families = [f for c in self._collectors for f in c.collect()]
                self._read_at = now
                self.reads += 1
            return self._families


def serve_metrics(address: MetricsAddress, collectors: Iterable[Any], *,
                  process: bool = True, name: str | None = None,
                  cache_s: float = DEFAULT_CACHE_S) -> MetricsServer:
    """Serve ``collectors`` (prometheus-client ``Collector`` objects) at ``address``.

    A scrape reads the collectors in the server's thread, at most once every
    ``cache_s`` (:class:`CachedCollectors`). With ``process`` the registry also has
    prometheus-client's process (CPU, memory, file descriptors) and
    garbage-collector collectors, labelled ``loader`` when a ``name`` is given.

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
    registry.register(CachedCollectors([*collectors, *_extra_collectors(process, name)],
                                       cache_s))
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
    they carry the daemon's ``loader`` label like everything else it exports)."""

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


def _extra_collectors(process: bool, name: str | None) -> list[Any]:
    if not process:
        return []
    from prometheus_client import CollectorRegistry, GCCollector, ProcessCollector

    scratch = CollectorRegistry(auto_describe=False)  # the collectors register themselves
    extra = [ProcessCollector(registry=scratch), GCCollector(registry=scratch)]
    if name is None:
        return extra
    return [_Labelled(c, {LABEL: name}) for c in extra]


class _One:
    """One metric family as a collector (``generate_latest`` formats one at a time)."""

    __slots__ = ("family",)

    def __init__(self, family: Any) -> None:
        self.family = family

    def collect(self) -> list[Any]:
        return [self.family]


_REQUEST_TIMEOUT_S = 5.0
_MAX_REQUEST_BYTES = 16384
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
    """The metrics HTTP server of a frame loop: rendered on the loop, served beside it.

    A scrape is answered from a cache: the exposition is rendered at most once every
    ``cache_s`` (a scrape that finds it older asks for one render, which every scrape
    arriving meanwhile shares), so a scraper at any rate costs the frame loop one
    render per ``cache_s``. The sockets are served by a thread of their own
    (:mod:`loader_rt.runtime.metrics_http`: the system calls of a request run there,
    with the GIL released, not in the frame loop's thread). The render runs in the
    loop *between frames*: with a :class:`FramePace`, in bursts that start right after
    a frame ends and hold only the metric families whose cost (measured at the
    previous renders) fits in ``budget * T``, so a frame's wake does not wait for a
    render; without one, one metric family per loop turn (``await asyncio.sleep(0)``
    between families). The live objects are read in the loop's own thread: no reads
    race the frame path. Use :func:`serve_metrics_loop` to start it.
    """

    def __init__(self, collectors: Sequence[Any], address: MetricsAddress,
                 pace: FramePace | None = None, *, cache_s: float = DEFAULT_CACHE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 <= cache_s <= MAX_CACHE_S:
            raise ValueError(f"cache_s must be 0..{MAX_CACHE_S:g} s, got {cache_s!r}")
        self._collectors = list(collectors)
        self._pace = pace
        self._costs: list[float] = []
        """Render time of each family at the last renders (seconds, by position)."""
        self.address = address
        """The bound address (the actual port when 0 was asked for)."""
        self.cache_s = cache_s
        self._clock = clock
        self._http: HttpThread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing = False
        self._render_lock = asyncio.Lock()
        self._cache: tuple[bytes, float] | None = None
        """The last exposition and when its render started (one object: read whole by
        the server thread)."""
        self._rendering: asyncio.Task[bytes] | None = None
        self.scrapes = 0
        self.renders = 0
        self.render_errors = 0

    @property
    def url(self) -> str:
        return f"http://{self.address}/metrics"

    async def _start(self, requested: MetricsAddress) -> None:
        try:
            listener = listen(requested.host, requested.port)
        except OSError as err:
            raise _bind_error(requested, err) from err
        port = int(listener.getsockname()[1])
        self.address = MetricsAddress(requested.host, port)
        self._loop = asyncio.get_running_loop()
        self._http = HttpThread(listener, self._answer, max_connections=_MAX_CONNECTIONS,
                                timeout_s=_REQUEST_TIMEOUT_S,
                                max_request_bytes=_MAX_REQUEST_BYTES)
        self._http.start()

    def cached(self) -> bytes | None:
        """The exposition if rendered less than ``cache_s`` ago, else None (any thread)."""
        cache = self._cache
        if cache is not None and self._clock() - cache[1] < self.cache_s:
            return cache[0]
        return None

    async def exposition(self) -> bytes:
        """The cached exposition, or a new render shared by every scrape waiting for it."""
        body = self.cached()
        if body is not None:
            return body
        if self._rendering is None:
            self._rendering = asyncio.get_running_loop().create_task(self._refresh())
        # shielded: a scrape whose client went away does not cancel the shared render
        return await asyncio.shield(self._rendering)

    async def _refresh(self) -> bytes:
        started = self._clock()  # "at most every cache_s" counts from a render's start
        try:
            body = await self.render()
        except BaseException:
            self.render_errors += 1
            raise
        finally:
            self._rendering = None
        self.renders += 1
        self._cache = (body, started)
        return body

    async def render(self) -> bytes:
        """The exposition text, rendered between frames (see the class docstring)."""
        from prometheus_client.exposition import generate_latest

        parts: list[bytes] = []
        pace, costs = self._pace, self._costs
        async with self._render_lock:  # one render at a time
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
                    # the next render's estimate of this family: its cost, forgotten slowly
                    if i < len(costs):
                        costs[i] = max(cost, 0.8 * costs[i])
                    else:
                        costs.append(cost)
                    i += 1
        return b"".join(parts)

    def _answer(self, line: bytes) -> Answer:
        """One request line (in the server thread): the reply, from the cache at once,
        or a future of it (the render, on the frame loop)."""
        parts = line.split()
        if len(parts) < 2 or parts[0] not in (b"GET", b"HEAD"):
            return _reply(b"405 Method Not Allowed", b"GET /metrics\n")
        if parts[1].split(b"?", 1)[0] not in (b"/metrics", b"/"):
            return _reply(b"404 Not Found", b"metrics are at /metrics\n")
        head = parts[0] == b"HEAD"
        body = self.cached()
        if body is not None:
            return self._ok(body, head)
        assert self._loop is not None
        return asyncio.run_coroutine_threadsafe(self._reply_rendered(head), self._loop)

    async def _reply_rendered(self, head: bool) -> Reply:
        try:
            body = await self.exposition()
        except asyncio.CancelledError:
            raise
        except Exception as err:  # a collector's bug must cost a scrape, never the daemon
            return _reply(b"500 Internal Server Error", f"{type(err).__name__}: {err}\n".encode())
        return self._ok(body, head)

    def _ok(self, body: bytes, head: bool) -> Reply:
        self.scrapes += 1
        return _reply(b"200 OK", b"" if head else body, _CONTENT_TYPE, length=len(body))

    async def aclose(self) -> None:
        """Stop listening, end the requests in flight, release the port (idempotent)."""
        http, self._http = self._http, None
        if http is None:
            return
        self._closing = True
        await asyncio.to_thread(http.close, _REQUEST_TIMEOUT_S)
        rendering = self._rendering
        if rendering is not None:  # ends at its next family (the closing flag)
            await asyncio.wait([rendering], timeout=_REQUEST_TIMEOUT_S)
            if rendering.done() and not rendering.cancelled():
                rendering.exception()  # retrieved: nobody else will


def _reply(status: bytes, body: bytes, content_type: bytes = b"text/plain; charset=utf-8",
           *, length: int | None = None) -> Reply:
    """The status line and headers (the server thread adds ``Connection``) and the body."""
    head = (b"HTTP/1.1 " + status + b"\r\nContent-Type: " + content_type
            + b"\r\nContent-Length: " + str(len(body) if length is None else length).encode()
            + b"\r\n")
    return head, body


async def serve_metrics_loop(address: MetricsAddress, collectors: Iterable[Any], *,
                             pace: FramePace | None = None, process: bool = True,
                             name: str | None = None,
                             cache_s: float = DEFAULT_CACHE_S) -> LoopMetricsServer:
    """Serve ``collectors`` at ``address`` from the running asyncio loop (the daemon's and
    the plant's choice: see :class:`LoopMetricsServer`), rendered at most once every
    ``cache_s``. With ``process``, also prometheus-client's process and
    garbage-collector collectors (labelled ``loader`` when a ``name`` is given).

    Raises
    ------
    ConfigError
        The address cannot be bound (in use, not local, permission): one line,
        raised before anything is opened by the caller.
    """
    server = LoopMetricsServer([*collectors, *_extra_collectors(process, name)], address,
                               pace, cache_s=cache_s)
    await server._start(address)
    return server


__all__ = ["DEFAULT_CACHE_S", "DEFAULT_HOST", "LABEL", "MAX_CACHE_S", "BusTally", "CachedCollectors", "FramePace",
           "LoopMetricsServer", "MetricsAddress", "MetricsServer",
           "add_metrics_arguments", "metrics_options", "parse_metrics_address", "serve_metrics",
           "serve_metrics_loop"]
