"""Processes for cross-process tests and tools: a python-can-remote server on
127.0.0.1 and the clean end of a process we started."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any


class ServerError(RuntimeError):
    """The python-can-remote server did not come up."""


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop_process(proc: subprocess.Popen[Any] | None) -> None:
    """End ``proc`` (one we started) if it still runs: CONT, TERM, then KILL."""
    if proc is None or proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGCONT)  # a stopped process acts on TERM only once resumed
        proc.terminate()
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


@dataclass
class RemoteServer:
    """A python-can-remote server on 127.0.0.1 (a virtual bus of its own behind it)."""

    url: str
    proc: subprocess.Popen[bytes]

    def stop(self) -> None:
        """Stop the server (the transport failure a test provokes)."""
        stop_process(self.proc)


@contextlib.contextmanager
def remote_server(name: str = "loader-rt") -> Iterator[RemoteServer]:
    """A fresh python-can-remote server for as long as the ``with`` lasts; ServerError
    if it does not listen within 10 s."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "--interface", "virtual", "--channel",
         f"{name}-{uuid.uuid4().hex}", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 10.0
        while True:
            if proc.poll() is not None:
                raise ServerError("the python-can-remote server exited at start-up")
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise ServerError("the python-can-remote server did not listen") from None
                time.sleep(0.02)  # polling a port against a deadline
        yield RemoteServer(f"ws://127.0.0.1:{port}/", proc)
    finally:
        stop_process(proc)


__all__ = ["RemoteServer", "ServerError", "free_port", "remote_server", "stop_process"]
