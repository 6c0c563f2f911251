"""Where frames come from: a log file or a live bus (both through ``loader_rt.bus``).

Frames keep the timestamps they carry: the logged time for a log file, the
python-can receive timestamp (wall clock) on a live bus. The process's own
clock is used only to decide when to stop and when to redraw.
"""

from __future__ import annotations

import contextlib
import gzip
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from loader_rt.bus import open_bus, read_log
from loader_rt.config import BusConfig
from loader_rt.errors import BusError, LogFormatError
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
        channel="" if message.channel is None else str(message.channel),
        dlc=int(message.dlc) if message.dlc is not None else None,
    )


def log_frames(path: str | Path, *, stdin: IO[bytes] | None = None) -> Iterator[Frame]:
    """Every frame of a log file python-can reads (``.blf .asc .log .csv .trc`` ...).

    ``name.asc.gz`` (any readable suffix, gzip-compressed) is decompressed to a
    temporary file first; ``"-"`` reads the log from standard input (or
    ``stdin``), its format recognised from its first bytes (BLF, ASC, candump
    ``.log``, TRC, python-can CSV; gzip allowed).

    Raises :class:`~loader_rt.errors.LogFormatError` (one line) if the file is
    missing, of an unknown format or cannot be parsed.
    """
    p = Path(path)
    if str(path) == "-":
        with tempfile.TemporaryDirectory(prefix="loader-rt-monitor-") as tmp:
            raw = Path(tmp) / "stdin"
            with raw.open("wb") as out:
                shutil.copyfileobj(stdin or sys.stdin.buffer, out)
            yield from _sniffed(raw, tmp, "standard input")
        return
    if p.suffix.lower() == ".gz":
        if not p.is_file():
            raise LogFormatError(f"cannot read log {str(p)!r}: no such file")
        with tempfile.TemporaryDirectory(prefix="loader-rt-monitor-") as tmp:
            inner = Path(tmp) / Path(p.stem).name
            _gunzip(p, inner, str(p))
            yield from _frames(inner, str(p))
        return
    yield from _frames(p, str(p))


def _frames(path: Path, shown: str) -> Iterator[Frame]:
    try:
        for message in read_log(path):
            yield as_frame(message)
    except LogFormatError as err:
        raise LogFormatError(str(err).replace(repr(str(path)), repr(shown))) from err


def _gunzip(src: Path, dst: Path, shown: str) -> None:
    try:
        with gzip.open(src, "rb") as fin, dst.open("wb") as fout:
            shutil.copyfileobj(fin, fout)
    except (OSError, EOFError) as err:
        raise LogFormatError(f"cannot decompress log {shown!r}: {err}") from err


_MAGIC = (
    (b"LOGG", ".blf"),
    (b";$FILEVERSION", ".trc"),
    (b"timestamp,arbitration_id", ".csv"),
)


def _sniffed(raw: Path, tmp: str, shown: str) -> Iterator[Frame]:
    with raw.open("rb") as f:
        head = f.read(4096)
    if head[:2] == b"\x1f\x8b":
        inner = Path(tmp) / "stdin-unzipped"
        _gunzip(raw, inner, shown)
        with inner.open("rb") as f:
            head = f.read(4096)
        raw = inner
    suffix = next((s for magic, s in _MAGIC if head.startswith(magic)), None)
    text = head.decode("latin-1")
    if suffix is None:
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        if first.startswith("("):
            suffix = ".log"  # candump -l: (timestamp) channel id#data
        elif first.lower().startswith(("date ", "base ")) or "\nbase hex" in text.lower():
            suffix = ".asc"
        elif first.startswith(";"):
            suffix = ".trc"
    if suffix is None:
        raise LogFormatError(f"cannot tell the log format of {shown}: not BLF, ASC, TRC, "
                             "python-can CSV or a candump log")
    named = raw.with_name(f"stdin{suffix}")
    raw.rename(named)
    yield from _frames(named, shown)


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
        self.stop_requested = False
        """Set (e.g. by a signal handler) to end :meth:`frames` at the next poll."""
        self._last_stamp: float | None = None
        self._last_local = clock()
        self.started = self._last_local

    def now_bus_s(self) -> float | None:
        """The present in the frames' time base: the last frame's timestamp plus the
        local time since it arrived (None before the first frame)."""
        if self._last_stamp is None:
            return None
        return self._last_stamp + (self._clock() - self._last_local)

    def silent_for_s(self) -> float:
        """Local seconds since the last frame (or since the start)."""
        return self._clock() - self._last_local

    def frames(self, *, duration_s: float | None = None,
               poll_s: float = 0.05) -> Iterator[Frame | None]:
        """Frames until ``duration_s`` has passed (forever if None) or a stop request.

        Yields ``None`` whenever ``poll_s`` passes without a frame, so the
        caller can redraw a live view and check timeouts on a silent bus.

        Raises
        ------
        BusError
            The bus failed while being read (e.g. the python-can-remote server
            stopped): one line naming the bus.
        """
        end = None if duration_s is None else self._clock() + duration_s
        while not self.stop_requested:
            now = self._clock()
            if end is not None and now >= end:
                return
            timeout = poll_s if end is None else max(0.0, min(poll_s, end - now))
            try:
                message = self._bus.recv(timeout=timeout)
            except Exception as err:  # python-can backends raise many types
                raise BusError(f"lost CAN bus {self.config.interface!r} "
                               f"channel {self.config.channel!r}: "
                               f"{type(err).__name__}: {err}".rstrip(": ")) from err
            if message is None:
                yield None
                continue
            frame = as_frame(message)
            self._last_stamp, self._last_local = frame.timestamp_s, self._clock()
            yield frame

    def close(self) -> None:
        """Shut the bus down (a failure to do so is not worth a traceback at the end)."""
        try:
            self._bus.shutdown()
        except Exception:  # the transport may already be gone (server stopped)
            # python-can would retry in BusABC.__del__ and print a traceback at exit
            with contextlib.suppress(AttributeError):
                self._bus._is_shutdown = True

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
