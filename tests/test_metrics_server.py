"""The metrics HTTP server on the asyncio loop: real sockets on 127.0.0.1, parsed with
prometheus-client's parser; wrong paths and methods, a stalled client, a collector that
raises, and closing with connections in flight (nothing logged, the port released); the
render cache (at most one render per ``cache_s``, shared by concurrent scrapes) on a
hand-driven clock, for the loop server and the thread server."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Iterator
from typing import Any

import pytest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.parser import text_string_to_metric_families

from loader_rt.errors import ConfigError
from loader_rt.runtime.exporter import BUCKETS_S, histogram_buckets, latency_family
from loader_rt.runtime.metrics import (
    CachedCollectors,
    LoopMetricsServer,
    MetricsAddress,
    serve_metrics,
    serve_metrics_loop,
)
from loader_rt.runtime.timing import LatencyHistogram


class Fixed:
    """A collector with known values (the expected ones are written out here)."""

    def __init__(self) -> None:
        self.calls = 0
        self.fail = False

    def collect(self) -> Iterator[Any]:
        self.calls += 1
        if self.fail:
            raise RuntimeError("collector bug")
        c = CounterMetricFamily("t_frames", "frames", labels=["loader"])
        c.add_metric(["a"], 41.0 + self.calls)
        yield c
        g = GaugeMetricFamily("t_force_newtons", "force", labels=["loader", "axis"])
        g.add_metric(["a", "pitch"], -2.5)
        yield g


async def _get(port: int, request: bytes) -> tuple[bytes, bytes]:
    """One request on a connection of its own, read to the server's close (a request
    that names no ``Connection`` gets ``Connection: close``: HTTP/1.1 keeps it open)."""
    if b"\r\n" in request and b"onnection:" not in request:
        line, _, rest = request.partition(b"\r\n")
        request = line + b"\r\nConnection: close\r\n" + rest
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(request)
        await writer.drain()
        async with asyncio.timeout(20):
            data = await reader.read()
    finally:
        writer.close()
    head, _, body = data.partition(b"\r\n\r\n")
    return head.split(b"\r\n", 1)[0], body


def _parse(body: bytes) -> dict[str, float]:
    return {s.name + str(sorted(s.labels.items())): s.value
            for f in text_string_to_metric_families(body.decode()) for s in f.samples}


def _errors(loop: asyncio.AbstractEventLoop) -> list[dict[str, Any]]:
    seen: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _loop, ctx: seen.append(ctx))
    return seen


@pytest.mark.asyncio
async def test_serves_families_and_refuses_other_paths_and_methods() -> None:
    col = Fixed()
    server = await serve_metrics_loop(MetricsAddress("127.0.0.1", 0), [col], process=False,
                                      cache_s=0.0)
    port = server.address.port
    try:
        assert port != 0 and server.url == f"http://127.0.0.1:{port}/metrics"
        status, body = await _get(port, b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
        assert status == b"HTTP/1.1 200 OK"
        assert _parse(body) == {"t_frames_total[('loader', 'a')]": 42.0,
                                "t_force_newtons[('axis', 'pitch'), ('loader', 'a')]": -2.5}
        assert (await _get(port, b"GET /other HTTP/1.1\r\n\r\n"))[0].endswith(b"404 Not Found")
        assert (await _get(port, b"POST /metrics HTTP/1.1\r\n\r\n"))[0].endswith(b"405 Method Not Allowed")
        status, body = await _get(port, b"HEAD /metrics HTTP/1.1\r\n\r\n")
        assert status.endswith(b"200 OK") and body == b""
        assert col.calls == 2  # GET and HEAD rendered; 404/405 did not
    finally:
        await server.aclose()


@pytest.mark.asyncio
async def test_a_collector_that_raises_costs_one_scrape_not_the_server() -> None:
    col = Fixed()
    server = await serve_metrics_loop(MetricsAddress("127.0.0.1", 0), [col], process=False)
    try:  # a failed render is not cached: the next scrape renders again
        col.fail = True
        status, body = await _get(server.address.port, b"GET /metrics HTTP/1.0\r\n\r\n")
        assert status.endswith(b"500 Internal Server Error") and b"collector bug" in body
        col.fail = False
        status, _ = await _get(server.address.port, b"GET /metrics HTTP/1.0\r\n\r\n")
        assert status.endswith(b"200 OK") and server.render_errors == 1 and server.scrapes == 1
    finally:
        await server.aclose()


@pytest.mark.asyncio
async def test_a_stalled_client_neither_blocks_others_nor_the_close() -> None:
    errors = _errors(asyncio.get_running_loop())
    server = await serve_metrics_loop(MetricsAddress("127.0.0.1", 0), [Fixed()], process=False)
    port = server.address.port
    stalled_r, stalled_w = await asyncio.open_connection("127.0.0.1", port)
    stalled_w.write(b"GET /metrics HTTP/1.1\r\n")  # headers never finished
    await stalled_w.drain()
    status, _ = await _get(port, b"GET /metrics HTTP/1.1\r\n\r\n")
    assert status.endswith(b"200 OK")
    await server.aclose()
    async with asyncio.timeout(20):
        assert await stalled_r.read() == b""  # the server let go of it
    stalled_w.close()
    with socket.socket() as s:  # nobody listens on the port any more (TIME_WAIT allowed)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen()
    assert errors == []


@pytest.mark.asyncio
async def test_a_port_in_use_is_a_one_line_config_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError) as err:
            await serve_metrics_loop(MetricsAddress("127.0.0.1", port), [Fixed()])
        with pytest.raises(ConfigError):
            serve_metrics(MetricsAddress("127.0.0.1", port), [Fixed()])
    assert "address already in use" in str(err.value) and "\n" not in str(err.value)


def test_the_thread_server_serves_the_same_text() -> None:
    """``serve_metrics`` (prometheus-client's thread; what the monitor can use)."""
    import urllib.request

    server = serve_metrics(MetricsAddress("127.0.0.1", 0), [Fixed()], process=True)
    try:
        with urllib.request.urlopen(server.url, timeout=20) as resp:
            got = _parse(resp.read())
        assert got["t_frames_total[('loader', 'a')]"] == 42.0
        assert any(k.startswith("process_cpu_seconds_total") for k in got)
    finally:
        server.close()


def test_histogram_buckets_against_hand_counted_values() -> None:
    """Known durations: each bucket holds the values at or below its edge, counted by
    hand here; the sum matches to HDR's 3 significant figures."""
    hist = LatencyHistogram()
    values_s = [5e-6] * 3 + [12e-6] * 2 + [99e-6, 101e-6] + [0.004] * 4 + [0.5]
    for v in values_s:
        hist.record_s(v)
    buckets, total_s = histogram_buckets(hist)
    edges = dict(buckets)
    expected = {le: sum(1 for v in values_s if v <= le) for le in BUCKETS_S}
    assert [edges[k] for k in edges if k != "+Inf"] == [expected[le] for le in BUCKETS_S]
    assert edges["+Inf"] == len(values_s)
    assert total_s == pytest.approx(sum(values_s), rel=1e-3)
    fam = latency_family("x_latency", "doc", ["instance"], [(["a"], hist)])
    assert fam.name == "x_latency_seconds" and fam.type == "histogram"


class Clock:
    """A clock the test moves by hand (seconds)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.asyncio
async def test_the_exposition_is_rendered_at_most_once_per_cache_period() -> None:
    col, clock = Fixed(), Clock()
    server = LoopMetricsServer([col], MetricsAddress("127.0.0.1", 0), cache_s=1.0, clock=clock)
    await server._start(MetricsAddress("127.0.0.1", 0))
    port = server.address.port
    request = b"GET /metrics HTTP/1.1\r\n\r\n"
    try:
        first = (await _get(port, request))[1]
        assert col.calls == 1 and _parse(first)["t_frames_total[('loader', 'a')]"] == 42.0
        clock.t += 0.999  # within the period: the same bytes, no render, whatever the rate
        many = await asyncio.gather(*(_get(port, request) for _ in range(6)))
        assert col.calls == 1 and all(body == first for _, body in many)
        clock.t += 0.001  # the period is over: the next scrape renders
        assert _parse((await _get(port, request))[1])["t_frames_total[('loader', 'a')]"] == 43.0
        clock.t += 5.0  # stale: concurrent scrapes share one render
        bodies = {body for _, body in await asyncio.gather(*(_get(port, request)
                                                             for _ in range(5)))}
        assert col.calls == 3 and len(bodies) == 1
        assert (server.renders, server.scrapes) == (3, 13)
    finally:
        await server.aclose()


def test_the_thread_server_reads_its_collectors_at_most_once_per_cache_period() -> None:
    col, clock = Fixed(), Clock()
    cached = CachedCollectors([col], 1.0, clock=clock)
    first = cached.collect()
    clock.t += 0.5
    assert cached.collect() is first and col.calls == 1
    clock.t += 0.5
    assert cached.collect() is not first and col.calls == 2 and cached.reads == 2


@pytest.mark.asyncio
async def test_a_flood_of_connections_is_closed_and_the_server_keeps_serving() -> None:
    """More than 8 open connections: the extra ones are closed at once; an overlong
    request and a client gone mid-request are dropped; then a scrape is served."""
    server = await serve_metrics_loop(MetricsAddress("127.0.0.1", 0), [Fixed()], process=False)
    port = server.address.port
    try:
        held = [await asyncio.open_connection("127.0.0.1", port) for _ in range(8)]
        for _, w in held:
            w.write(b"GET /metrics HTTP/1.1\r\n")  # headers never finished: held open
            await w.drain()
        extra_r, extra_w = await asyncio.open_connection("127.0.0.1", port)
        async with asyncio.timeout(20):
            assert await extra_r.read() == b""  # closed at once, no reply
        extra_w.close()
        for _, w in held:
            w.close()
        long_r, long_w = await asyncio.open_connection("127.0.0.1", port)
        try:  # dropped unanswered (with unread data: the close may be a reset)
            long_w.write(b"GET /" + b"x" * 70_000)  # no end of headers in 16 kB
            await long_w.drain()
            async with asyncio.timeout(20):
                assert b"200 OK" not in await long_r.read()
        except ConnectionResetError:
            pass
        long_w.close()
        _gone_r, gone_w = await asyncio.open_connection("127.0.0.1", port)
        gone_w.write(b"GET /metr")
        gone_w.close()  # gone before its request was complete
        async with asyncio.timeout(20):
            while True:  # the held connections are released as their clients close
                status, _ = await _get(port, b"GET /metrics HTTP/1.1\r\n\r\n")
                if status:
                    break
                await asyncio.sleep(0.01)  # retry interval, not a wait for a result
        assert status.endswith(b"200 OK")
    finally:
        await server.aclose()


async def _read_reply(reader: asyncio.StreamReader) -> tuple[bytes, bytes]:
    head = await reader.readuntil(b"\r\n\r\n")
    length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length:")))
    return head, await reader.readexactly(length)


@pytest.mark.asyncio
async def test_a_kept_alive_connection_serves_one_scrape_after_another() -> None:
    """HTTP/1.1 keep-alive (what Prometheus' scraper does): the replies say so, the
    connection stays open for the next request; ``Connection: close`` still closes."""
    col = Fixed()
    server = await serve_metrics_loop(MetricsAddress("127.0.0.1", 0), [col], process=False,
                                      cache_s=0.0)
    reader, writer = await asyncio.open_connection("127.0.0.1", server.address.port)
    try:
        async with asyncio.timeout(20):
            for n in range(3):
                writer.write(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
                head, body = await _read_reply(reader)
                assert b"200 OK" in head and b"Connection: keep-alive" in head
                assert _parse(body)["t_frames_total[('loader', 'a')]"] == 42.0 + n
            writer.write(b"GET /metrics HTTP/1.1\r\nConnection: close\r\n\r\n")
            head, _ = await _read_reply(reader)
            assert b"Connection: close" in head
            assert await reader.read() == b""  # and closed
        assert col.calls == 4 and server.scrapes == 4
    finally:
        writer.close()
        await server.aclose()
