"""The metrics server's sockets, served by a thread of their own beside the frame loop.

Why a thread, and why this small: a scrape's socket work (accept, read the request,
write ~15 kB, close) costs ~100 us of system calls and, through asyncio's transports,
~200 us more of Python in the loop (measured: ~325 us of CPU per request served by an
``asyncio.Protocol`` server, ~105 us by this loop), and a callback of the frame loop's
own thread delays any frame whose timer fires meanwhile. Here the system calls run
in this thread with the GIL released (on the other core, beside the frames); its
Python between them is a few statements per request. It never renders: a request
the cache cannot answer is handed to the frame loop (``ask``), which renders between
frames and wakes this thread with the result.

The thread starts before the daemon applies its real-time options (``rt.apply``
sets the scheduling class and CPU affinity of the calling thread only): it keeps the
default class, so under ``--fifo`` it never preempts the frame thread.

One ``selectors`` loop multiplexes the listening socket, the connections (each: a
request of at most 16 kB within 5 s, its reply, then the next request if the client
keeps the connection alive, as Prometheus does, else close) and a wake-up pair; at most
``max_connections`` are open, more are closed at once (a scraper retries, a flood
costs nothing).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

Reply = tuple[bytes, bytes]
"""The status line and headers, each ending in CRLF (this thread adds ``Connection``
and the blank line), and the body."""

Answer = Reply | concurrent.futures.Future[Reply]
"""A reply now, or one to come (the frame loop's render)."""


@dataclass(eq=False)
class _Connection:
    sock: socket.socket
    deadline_s: float
    request: bytearray = field(default_factory=bytearray)
    pending: concurrent.futures.Future[Reply] | None = None
    out: memoryview | None = None
    keep_alive: bool = False


def _keeps_alive(request: bytes) -> bool:
    """HTTP/1.1 keeps the connection unless the client says ``close``; HTTP/1.0 closes it
    unless the client says ``keep-alive`` (Prometheus' scraper keeps it)."""
    line, _, headers = request.partition(b"\n")
    connection = b""
    for header in headers.lower().split(b"\n"):
        name, _, value = header.partition(b":")
        if name.strip() == b"connection":
            connection = value.strip()
    if line.rstrip().endswith(b"HTTP/1.1"):
        return connection != b"close"
    return connection == b"keep-alive"


class HttpThread:
    """Serve ``answer(request_line)`` on ``listener`` until :meth:`close`.

    ``answer`` runs in this thread and must be quick: a :data:`Reply`, or a future
    completed by another thread (the frame loop), whose result is the reply. A request
    must be complete ``timeout_s`` after its first byte; a kept-alive connection (HTTP
    keep-alive, as Prometheus scrapes) may wait ``idle_s`` for its next request.
    """

    def __init__(self, listener: socket.socket, answer: Callable[[bytes], Answer], *,
                 max_connections: int = 8, timeout_s: float = 5.0, idle_s: float = 60.0,
                 max_request_bytes: int = 16384) -> None:
        self._listener = listener
        self._answer = answer
        self._max_connections = max_connections
        self._timeout_s = timeout_s
        self._idle_s = idle_s
        self._max_request = max_request_bytes
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._closing = False
        self._connections: dict[socket.socket, _Connection] = {}
        self._thread = threading.Thread(target=self._serve, name="loader-rt-metrics",
                                        daemon=True)

    def start(self) -> None:
        self._listener.setblocking(False)
        self._thread.start()

    def wake(self) -> None:
        """From any thread: look at the pending replies now."""
        with contextlib.suppress(BlockingIOError, OSError):  # a full pipe is awake already
            self._wake_w.send(b"\0")

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop: every connection closed (a request in flight gets nothing), the port
        released (idempotent)."""
        self._closing = True
        self.wake()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        for sock in (self._listener, self._wake_r, self._wake_w):
            sock.close()

    # ------------------------------------------------------------------ the thread

    def _serve(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        try:
            while not self._closing:
                now = time.monotonic()
                deadlines = [c.deadline_s for c in self._connections.values()]
                wait = max(0.0, min(deadlines) - now) if deadlines else None
                for key, mask in sel.select(wait):
                    if key.fileobj is self._listener:
                        self._accept(sel)
                    elif key.fileobj is self._wake_r:
                        with contextlib.suppress(BlockingIOError):
                            self._wake_r.recv(4096)
                    else:
                        self._io(sel, key.data, mask)
                self._deliver(sel)
                now = time.monotonic()
                for conn in [c for c in self._connections.values() if c.deadline_s <= now]:
                    self._drop(sel, conn)  # stalled: let go of it
        finally:
            for conn in list(self._connections.values()):
                self._drop(sel, conn)
            sel.close()

    def _accept(self, sel: selectors.BaseSelector) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. out of file descriptors: the scraper retries
            if len(self._connections) >= self._max_connections:
                sock.close()
                continue
            sock.setblocking(False)
            conn = _Connection(sock, time.monotonic() + self._timeout_s)
            self._connections[sock] = conn
            sel.register(sock, selectors.EVENT_READ, conn)

    def _io(self, sel: selectors.BaseSelector, conn: _Connection, mask: int) -> None:
        try:
            if mask & selectors.EVENT_READ and conn.pending is None and conn.out is None:
                data = conn.sock.recv(65536)
                if not data:
                    self._drop(sel, conn)  # gone (before a request was complete, or idle)
                    return
                if not conn.request:  # a request starts: it has timeout_s to arrive whole
                    conn.deadline_s = time.monotonic() + self._timeout_s
                conn.request += data
                end = conn.request.find(b"\r\n\r\n")
                if end < 0:
                    end = conn.request.find(b"\n\n")
                if end < 0:
                    if len(conn.request) > self._max_request:
                        self._drop(sel, conn)  # an overlong request
                    return
                request = bytes(conn.request[:end])
                conn.keep_alive = _keeps_alive(request) and not self._closing
                answer = self._answer(request.split(b"\n", 1)[0])
                if isinstance(answer, tuple):
                    self._reply(sel, conn, answer)
                else:
                    conn.pending = answer
                    answer.add_done_callback(lambda _f: self.wake())
            elif mask & selectors.EVENT_WRITE and conn.out is not None:
                self._send(sel, conn)
        except OSError:
            self._drop(sel, conn)  # reset by the peer, or another socket error

    def _deliver(self, sel: selectors.BaseSelector) -> None:
        for conn in list(self._connections.values()):
            future = conn.pending
            if future is None or not future.done():
                continue
            conn.pending = None
            try:
                reply = future.result()
            except BaseException:  # the frame loop already made a 500 of a render error
                self._drop(sel, conn)
                continue
            self._reply(sel, conn, reply)

    def _reply(self, sel: selectors.BaseSelector, conn: _Connection, reply: Reply) -> None:
        head, body = reply
        connection = b"Connection: keep-alive\r\n\r\n" if conn.keep_alive else \
            b"Connection: close\r\n\r\n"
        conn.out = memoryview(b"".join((head, connection, body)))
        sel.modify(conn.sock, selectors.EVENT_WRITE, conn)
        try:
            self._send(sel, conn)
        except OSError:
            self._drop(sel, conn)

    def _send(self, sel: selectors.BaseSelector, conn: _Connection) -> None:
        assert conn.out is not None
        try:
            n = conn.sock.send(conn.out)
        except (BlockingIOError, InterruptedError):
            return
        conn.out = conn.out[n:]
        if conn.out:
            return
        if not conn.keep_alive:
            self._drop(sel, conn)  # all written: close (Connection: close)
            return
        conn.out, conn.request = None, bytearray()  # the next request, on this connection
        conn.deadline_s = time.monotonic() + self._idle_s
        sel.modify(conn.sock, selectors.EVENT_READ, conn)

    def _drop(self, sel: selectors.BaseSelector, conn: _Connection) -> None:
        if self._connections.pop(conn.sock, None) is None:
            return
        with contextlib.suppress(KeyError, ValueError, OSError):
            sel.unregister(conn.sock)
        if conn.pending is not None:
            conn.pending.cancel()
        conn.sock.close()


def listen(host: str, port: int, *, backlog: int = 64) -> socket.socket:
    """A listening TCP socket on ``host:port`` (``OSError`` if it cannot be bound)."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(backlog)
    except OSError:
        sock.close()
        raise
    return sock


__all__ = ["Answer", "HttpThread", "Reply", "listen"]
