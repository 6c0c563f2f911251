"""Prometheus metrics of a running daemon or plant: the address, the bus tally, the server.

``--metrics ADDR:PORT`` (``run``, ``plant``; the monitor calls :func:`serve_metrics`
with its own collector) serves the live counters of the process in the Prometheus
text format at ``http://ADDR:PORT/metrics``. What is exported and how it is read
from the frame path's objects is in :mod:`loader_rt.runtime.exporter`.

Where the work happens, and why there
-------------------------------------
prometheus-client's HTTP server runs in its own thread; a scrape reads the live
objects only then (a custom collector), so the frame path does nothing for the
metrics except :class:`BusTally`'s one list increment per frame sent or received
(the bus load has no other source: nothing else counts the frames and their
lengths). The alternative, serving from the asyncio loop between frames, has the
same exposure to the frame timing -- a scrape is Python work holding the GIL (or
the loop) for its duration, and a frame whose deadline falls inside it wakes late
by what is left of it -- but it would need a hook in the frame loop and would put
the HTTP parsing and the socket writes on the loop thread too. With the thread, a
frame never waits for more than the Python work of one scrape (the frame thread
blocks in its timer wait between frames, so it is never preempted by the
scraper: CPython forces a GIL hand-over only after the 5 ms switch interval, far
longer than a frame's work). ``tools/bench_metrics.py`` measures the effect on
wake latency and compute time against a run without metrics in the same process.

prometheus-client is imported only when a server starts (it costs ~80 ms of
start-up; ``run`` without ``--metrics`` does not pay it).
"""

from __future__ import annotations

import argparse
import errno
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loader_rt.errors import ConfigError

if TYPE_CHECKING:
    import threading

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
                  process: bool = True) -> MetricsServer:
    """Serve ``collectors`` (prometheus-client ``Collector`` objects) at ``address``.

    Each scrape calls every collector's ``collect()`` in the server's thread. With
    ``process`` the registry also has prometheus-client's process (CPU, memory,
    file descriptors) and garbage-collector collectors.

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
    from prometheus_client import CollectorRegistry, GCCollector, ProcessCollector
    from prometheus_client.exposition import start_http_server

    registry = CollectorRegistry(auto_describe=False)
    for collector in collectors:
        registry.register(collector)
    if process:
        ProcessCollector(registry=registry)
        GCCollector(registry=registry)
    try:
        httpd, thread = start_http_server(address.port, address.host, registry=registry)
    except OSError as err:
        why = {errno.EADDRINUSE: "address already in use (another daemon or exporter on it?)",
               errno.EADDRNOTAVAIL: "not an address of this host",
               errno.EACCES: "permission denied (ports below 1024 need privileges)"}.get(
                   err.errno or 0, err.strerror or str(err))
        raise ConfigError(f"--metrics {address}: cannot listen: {why}") from err
    port = int(httpd.server_port)
    return MetricsServer(httpd, thread, MetricsAddress(address.host, port))


__all__ = ["DEFAULT_HOST", "BusTally", "MetricsAddress", "MetricsServer",
           "add_metrics_arguments", "metrics_options", "parse_metrics_address", "serve_metrics"]
