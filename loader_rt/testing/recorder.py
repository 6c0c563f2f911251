"""A bus recorder for cross-process tests and tools: a client of its own on a thread,
keeping every frame with its arrival time (``time.monotonic()`` of this process) and,
if given, what ``decode`` makes of it (a frame it returns None for is kept undecoded)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, NamedTuple, TypeVar

from loader_rt.bus import Frame, open_bus
from loader_rt.config import BusConfig

T = TypeVar("T")


class Recorded(NamedTuple, Generic[T]):
    arrival_s: float
    """``time.monotonic()`` of this process when the recorder received it."""
    frame: Frame
    decoded: T | None


class BusRecorder(Generic[T]):
    """Every frame on ``bus`` (a :class:`BusConfig`), received on a thread."""

    def __init__(self, bus: BusConfig, decode: Callable[[Frame], T | None] | None = None
                 ) -> None:
        self.bus = open_bus(bus)
        self._decode = decode
        self._frames: list[Recorded[T]] = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        recv, decode = self.bus.recv, self._decode
        while not self._done.is_set():
            frame = recv(timeout=0.05)
            if frame is None:
                continue
            rec = Recorded(time.monotonic(), frame, decode(frame) if decode else None)
            with self._lock:
                self._frames.append(rec)

    def since(self, index: int = 0) -> list[Recorded[T]]:
        """The frames recorded from ``index`` on, in arrival order."""
        with self._lock:
            return self._frames[index:]

    def __len__(self) -> int:
        with self._lock:
            return len(self._frames)

    def close(self) -> None:
        self._done.set()
        self._thread.join(5)
        with contextlib.suppress(Exception):  # the server may be gone already
            self.bus.shutdown()

    def __enter__(self) -> BusRecorder[T]:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["BusRecorder", "Recorded"]
