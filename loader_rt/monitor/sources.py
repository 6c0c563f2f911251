"""Where frames come from: a log file or a live bus (both through ``loader_rt.bus``).

Frames keep the timestamps they carry: the logged time for a log file, the
python-can receive timestamp (wall clock) on a live bus. The process's own
clock is used only to decide when to stop and when to redraw.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from loader_rt.bus import open_bus, read_log
from loader_rt.config import BusConfig
from loader_rt.errors import BusError
from loader_rt.monitor.analyzer import Frame

__all__ = ["LiveSource", "as_frame", "log_frames"]


def as_frame(message: Any) -> Frame:
    """A :class:`~loader_rt.monitor.analyzer.Frame` from a python-can ``Message``."""
    return Frame(
        arbitration_id=int(message.arbitration_id),
        data=bytes(message.data),
        timestamp_s=float(message.timestamp),
        is_extended_id=bool(message.is_extended_id),
        is_fd=bool(message.is_fd),
        bitrate_switch=bool(message.bitrate_switch),
        is_remote=bool(message.is_remote_frame),
        is_error=bool(message.is_error_frame),
    )


def log_frames(path: str | Path) -> Iterator[Frame]:
    """Every frame of a log file python-can reads (``.blf .asc .log .csv .trc`` ...).

    Raises :class:`~loader_rt.errors.LogFormatError` (one line) if the file is
    missing, of an unknown format or cannot be parsed.
    """
    for message in read_log(path):
        yield as_frame(message)


class LiveSource:
    """Frames from a live bus, opened exactly as configured.

    Parameters
    ----------
    config
        The bus to open (``BusError`` if it cannot be opened).
    clock
        Monotonic clock deciding when to stop (not the frames' time base).
    """

    def __init__(self, config: BusConfig, *, clock: Callable[[], float] = time.monotonic,
                 bus: Any = None) -> None:
        self.config = config
        self._clock = clock
        self._bus = bus if bus is not None else open_bus(config)

    def frames(self, *, duration_s: float | None = None,
               poll_s: float = 0.05) -> Iterator[Frame | None]:
        """Frames until ``duration_s`` has passed (forever if None).

        Yields ``None`` whenever ``poll_s`` passes without a frame, so the
        caller can redraw a live view on a silent bus.
        """
        end = None if duration_s is None else self._clock() + duration_s
        while True:
            now = self._clock()
            if end is not None and now >= end:
                return
            timeout = poll_s if end is None else max(0.0, min(poll_s, end - now))
            try:
                message = self._bus.recv(timeout=timeout)
            except Exception as err:  # python-can backends raise many types
                raise BusError(f"cannot read CAN bus {self.config.interface!r} "
                               f"channel {self.config.channel!r}: {err}") from err
            yield None if message is None else as_frame(message)

    def close(self) -> None:
        """Shut the bus down."""
        self._bus.shutdown()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
