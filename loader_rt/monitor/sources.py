"""Where frames come from: a log file or a live bus (both through ``loader_rt.bus``).

Frames keep the timestamps they carry: the logged time for a log file, the
python-can receive timestamp (wall clock) on a live bus. The process's own
clock is used only to decide when to stop and when to redraw.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from loader_rt.bus import GunzipStream, LogCut, open_bus, read_log
from loader_rt.config import BusConfig
from loader_rt.errors import BusError, LogFormatError
from loader_rt.monitor.analyzer import Frame

__all__ = ["LiveSource", "LogSource", "as_frame", "log_frames"]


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


class LogSource:
    """Every frame of a log file python-can reads (``.blf .asc .log .csv .trc`` ...),
    streamed; after the last, :attr:`cut` says where the log ended early, if it did.

    ``name.asc.gz`` (any text suffix, gzip-compressed) is decompressed on the fly;
    ``"-"`` reads the log from standard input (or ``stdin``), its format recognised
    from its first bytes (BLF, ASC, candump ``.log``, TRC, python-can CSV; gzip
    allowed). Nothing is spooled to disk or held whole in memory.

    Iterating raises :class:`~loader_rt.errors.LogFormatError` (one line) if the file
    is missing, of an unknown format or cannot be parsed before its first frame.
    """

    def __init__(self, path: str | Path, *, stdin: IO[bytes] | None = None) -> None:
        self.path = path
        self.stdin = stdin
        self.shown = "standard input" if str(path) == "-" else str(path)
        self.cut: LogCut | None = None

    def __iter__(self) -> Iterator[Frame]:
        if str(self.path) == "-":
            raw: IO[bytes] = self.stdin or sys.stdin.buffer
            stream, fmt = _sniffed(raw, self.shown)
            reading = read_log("-", stream=stream, fmt=fmt)
        else:
            reading = read_log(self.path)
        try:
            for message in reading:
                yield as_frame(message)
        except LogFormatError as err:
            raise LogFormatError(str(err).replace("'-'", self.shown)) from err
        self.cut = reading.cut


def log_frames(path: str | Path, *, stdin: IO[bytes] | None = None) -> Iterator[Frame]:
    """The frames of :class:`LogSource` (without its cut)."""
    yield from LogSource(path, stdin=stdin)


class _Replayed(io.RawIOBase):
    """A stream that gives ``head`` back before the rest of ``rest`` (the bytes read to
    tell the format, returned to the parser without spooling the stream)."""

    def __init__(self, head: bytes, rest: IO[bytes]) -> None:
        self._head, self._rest = head, rest

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        if self._head:
            n = min(len(view), len(self._head))
            view[:n] = self._head[:n]
            self._head = self._head[n:]
            return n
        data = self._rest.read(len(view))
        view[:len(data)] = data
        return len(data)


_MAGIC = (
    (b"LOGG", ".blf"),
    (b";$FILEVERSION", ".trc"),
    (b"timestamp,arbitration_id", ".csv"),
)
_SNIFF_BYTES = 4096


def _head(raw: IO[bytes]) -> bytes:
    """Up to :data:`_SNIFF_BYTES` from ``raw`` (a pipe may give them in pieces)."""
    parts, n = [], 0
    while n < _SNIFF_BYTES:
        data = raw.read(_SNIFF_BYTES - n)
        if not data:
            break
        parts.append(data)
        n += len(data)
    return b"".join(parts)


def _sniffed(raw: IO[bytes], shown: str) -> tuple[IO[bytes], str]:
    """The stream (its first bytes given back) and its format suffix, from its first
    bytes; ``LogFormatError`` if it is none the monitor reads."""
    try:
        head = _head(raw)
    except OSError as err:
        raise LogFormatError(f"cannot read {shown}: {err.strerror or err}") from err
    stream: IO[bytes] = io.BufferedReader(_Replayed(head, raw))
    gz = head[:2] == b"\x1f\x8b"
    if gz:  # the format inside: read_log decompresses the stream itself
        head = _head(GunzipStream(io.BytesIO(head)))  # type: ignore[arg-type]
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
    return stream, suffix + (".gz" if gz else "")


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
