"""Shared test set-up: hypothesis profiles and a python-can-remote server.

Hypothesis: ``ci`` is derandomized (the same examples on every run, so a CI
failure is reproducible and a pass is not luck) and has no deadline (the CI
machine is shared); ``dev`` keeps hypothesis' random exploration for local
runs. The profile is ``$HYPOTHESIS_PROFILE`` if set, else ``ci`` when
``CI=true`` (as ``.ci/run`` and most CI services set it), else ``dev``.
"""

from __future__ import annotations

import gc
import importlib.util
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

import pytest
from hypothesis import settings

from loader_rt.testing.processes import RemoteServer, stop_process  # noqa: F401 (the tests')
from loader_rt.testing.processes import remote_server as remote_server_process
from loader_rt.testing.recorder import BusRecorder

T = TypeVar("T")

settings.register_profile("ci", derandomize=True, deadline=None, database=None,
                          print_blob=True)
settings.register_profile("dev", deadline=None)


def _profile() -> str:
    chosen = os.environ.get("HYPOTHESIS_PROFILE")
    if chosen:
        return chosen
    return "ci" if os.environ.get("CI", "").lower() in ("true", "1") else "dev"


settings.load_profile(_profile())


# --------------------------------------------------------------- python-can-remote


def free_udp_ports(n: int, family: int = socket.AF_INET) -> list[int]:
    """``n`` distinct free UDP ports on the loopback of ``family`` (all bound at once, so
    none repeats, then released for the test's peers)."""
    host = "::1" if family == socket.AF_INET6 else "127.0.0.1"
    socks = []
    for _ in range(n):
        s = socket.socket(family, socket.SOCK_DGRAM)
        s.bind((host, 0))
        socks.append(s)
    ports = [int(s.getsockname()[1]) for s in socks]
    for s in socks:
        s.close()
    return ports


def wait_for_frame(url: str, arb_id: int, procs: list[subprocess.Popen[str]], *,
                   timeout_s: float = 30.0) -> None:
    """Read the python-can-remote bus at ``url`` until a frame on ``arb_id`` passes (the
    processes in ``procs`` must keep running meanwhile)."""
    import can

    with can.Bus(interface="remote", channel=url) as bus:
        deadline = time.monotonic() + timeout_s
        while True:
            assert all(p.poll() is None for p in procs), "a process ended while waiting"
            assert time.monotonic() < deadline, f"no frame on 0x{arb_id:x} in {timeout_s:g} s"
            frame = bus.recv(0.2)
            if frame is not None and frame.arbitration_id == arb_id and not frame.is_extended_id:
                return


def wait_for(what: str, ok: Callable[[], bool], procs: dict[str, subprocess.Popen[str]],
             timeout_s: float) -> None:
    """Poll ``ok`` until it holds (bounded); fail if one of ``procs`` (by name) ends or
    ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while not ok():
        for name, proc in procs.items():
            assert proc.poll() is None, f"{name} exited early while waiting for {what}"
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)  # polling the recorder against a deadline


def decoded(rec: BusRecorder[T], since: int = 0) -> list[T]:
    """What ``rec`` decoded from its frame ``since`` on, in arrival order (the frames its
    decoder passed over left out)."""
    return [r.decoded for r in rec.since(since) if r.decoded is not None]


def refused(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """``loader-rt <argv>`` in this process: exit 2 with one line on stderr (no
    traceback); that line."""
    from loader_rt.cli import main

    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def loader_rt(*argv: str, capture: bool = False) -> subprocess.Popen[str]:
    """``loader-rt <argv>`` started in its own process (this interpreter); its output
    piped if ``capture``, else discarded."""
    out = subprocess.PIPE if capture else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, "-m", "loader_rt", *argv], stdout=out,
                            stderr=out, text=True)


def never_engaged(daemon: subprocess.Popen[str]) -> dict[str, Any]:
    """SIGTERM to a ``loader-rt run --json`` that found its drive latched: its summary,
    the pitch axis latched or stopped, exit 5 (never engaged: the operator's re-arm is
    due)."""
    daemon.send_signal(signal.SIGTERM)
    out, err = daemon.communicate(timeout=20)
    summary: dict[str, Any] = json.loads(out)
    assert summary["axes"]["pitch"]["phase"] in ("latched", "stopped"), summary["axes"]
    assert daemon.returncode == 5, err
    return summary


def load_tool(name: str) -> ModuleType:
    """``tools/<name>.py`` imported as a module (the tools are scripts, not a package)."""
    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_tool", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def can_remote_server() -> Iterator[RemoteServer]:
    """A fresh python-can-remote server; ``.url`` is the bus channel, ``.stop()`` kills it."""
    with remote_server_process("conftest-remote") as server:
        yield server


@pytest.fixture
def remote_server(can_remote_server: RemoteServer) -> str:
    """The URL of a fresh python-can-remote server (the bus channel to give ``-c``)."""
    return can_remote_server.url


# --------------------------------------------------------------------------- leaks

class _Opened:
    """Every python-can bus opened in this process, and whether it was shut down."""

    def __init__(self) -> None:
        self.live: dict[int, str] = {}
        self.count = 0

    def install(self) -> None:
        import can

        opened = self
        init, shutdown = can.BusABC.__init__, can.BusABC.shutdown

        def tracked_init(bus: can.BusABC, *args: object, **kwargs: object) -> None:
            init(bus, *args, **kwargs)  # type: ignore[arg-type]
            opened.live[id(bus)] = f"{type(bus).__name__}({getattr(bus, 'channel_info', '?')})"
            opened.count += 1

        def tracked_shutdown(bus: can.BusABC) -> None:
            opened.live.pop(id(bus), None)
            shutdown(bus)

        can.BusABC.__init__ = tracked_init  # type: ignore[method-assign]
        can.BusABC.shutdown = tracked_shutdown  # type: ignore[method-assign]


_OPENED = _Opened()
_OPENED.install()


class _PendingTasks(logging.Handler):
    """asyncio's "Task was destroyed but it is pending!": a task left behind."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.seen: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "Task was destroyed but it is pending" in text:
            self.seen.append(text.splitlines()[0])


_PENDING = _PendingTasks()
logging.getLogger("asyncio").addHandler(_PENDING)
_LOOPS = [0]
"""Event loops created in this process (a test that made none leaves no task)."""


def _count_loops() -> None:
    import asyncio

    init = asyncio.BaseEventLoop.__init__

    def counted(loop: asyncio.BaseEventLoop, *args: object, **kwargs: object) -> None:
        init(loop, *args, **kwargs)  # type: ignore[arg-type]
        _LOOPS[0] += 1

    asyncio.BaseEventLoop.__init__ = counted  # type: ignore[method-assign]


_count_loops()


@pytest.fixture(autouse=True)
def _no_leaked_bus_or_task() -> Iterator[None]:
    """Fail a test that leaves a python-can bus open or an asyncio task pending (the
    daemon and the tools must close what they open; a leak in a test hides one there)."""
    before = set(_OPENED.live)
    pending = len(_PENDING.seen)
    loops = _LOOPS[0]
    yield
    leaked = [name for key, name in _OPENED.live.items() if key not in before]
    for key in [k for k in _OPENED.live if k not in before]:
        del _OPENED.live[key]  # report a leak once
    if _LOOPS[0] != loops:
        gc.collect()  # a pending task is reported when it is collected
    tasks = _PENDING.seen[pending:]
    assert not leaked, f"buses left open: {leaked}"
    assert not tasks, f"asyncio tasks left pending: {tasks}"
