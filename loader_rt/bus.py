"""The only module that imports python-can.

Buses are opened exactly as configured: python-can's implicit configuration
(``~/.canrc``, ``CAN_*`` environment variables) is ignored, because a daemon
must open the bus it was told to and no other.

Every python-can call that can fail at run time goes through a helper here,
which turns whatever the backend raises into the project's error root:

==========================  =================================================
call                        raises (all :class:`~loader_rt.errors.BusError`)
==========================  =================================================
``send_frame(bus, frame)``  ``BusClosedError`` if the transport is gone,
                            ``BusSendError`` otherwise (full queue, timeout)
``recv_frame(bus, t)``      ``BusClosedError`` / ``BusReceiveError``
``shutdown_bus(bus)``       ``BusError``; the bus is marked shut down anyway
==========================  =================================================

Logs are written through :class:`LogWriter` (``open_log_writer``): it flushes
to the operating system at least every ``flush_interval_s`` of frame time, so
a SIGKILL or a crash loses at most that much of the record, refuses to
overwrite an existing file unless ``force=True``, refuses formats that could
not be read back, and raises :class:`~loader_rt.errors.LogWriteError` when the
disk fails.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import errno
import importlib.util
import io
import itertools
import os
import struct
import zlib
from collections.abc import Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, BinaryIO

import can
import can.cli
import numpy as np

from loader_rt.config import BusConfig
from loader_rt.errors import (
    BusClosedError,
    BusError,
    BusReceiveError,
    BusSendError,
    LogFormatError,
    LogWriteError,
)

Bus = can.BusABC
Frame = can.Message

__all__ = [
    "DEFAULT_FLUSH_INTERVAL_S",
    "Bus",
    "ContainedBus",
    "Frame",
    "GunzipStream",
    "LogCut",
    "LogReading",
    "LogWriter",
    "add_bus_arguments",
    "blf_to_mf4",
    "bus_config_from_args",
    "check_log_path",
    "log_frame",
    "make_frame",
    "make_remote_frame",
    "mf4_journal_path",
    "open_bus",
    "open_log_writer",
    "read_log",
    "recv_frame",
    "send_frame",
    "shutdown_bus",
]


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's own ``-i/-c/-b`` (and ``--fd``, ``--bus-kwargs`` ...) bus arguments."""
    can.cli.add_bus_arguments(parser)


def bus_config_from_args(args: argparse.Namespace, default: BusConfig) -> BusConfig:
    """``default`` with whatever bus arguments were given on the command line."""
    values = vars(args)
    kwargs = dict(default.kwargs)
    kwargs.update(values.get("bus_kwargs", {}) or {})
    if "timing" in values:
        kwargs["timing"] = values["timing"]
    data_bitrate = values.get("data_bitrate")
    return BusConfig(
        interface=values.get("interface", default.interface),
        channel=str(values.get("channel", default.channel)),
        bitrate=int(values.get("bitrate", default.bitrate)),
        fd=bool(values.get("fd", default.fd)),
        data_bitrate=int(data_bitrate) if data_bitrate else default.data_bitrate,
        kwargs=tuple(sorted(kwargs.items())),
    )


def open_bus(config: BusConfig, **extra: Any) -> can.BusABC:
    """Open the bus described by ``config``; ``BusError`` with the reason if it fails."""
    kwargs: dict[str, Any] = dict(config.kwargs)
    kwargs.update(extra)
    if config.interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
    if config.fd and config.data_bitrate:
        kwargs.setdefault("data_bitrate", config.data_bitrate)  # the FD data phase
    try:
        return can.Bus(
            interface=config.interface,
            channel=config.channel,
            bitrate=config.bitrate,
            fd=config.fd,
            ignore_config=True,
            **kwargs,
        )
    except Exception as err:  # python-can backends raise many types; report them all
        raise BusError(
            f"cannot open CAN bus interface={config.interface!r} channel={config.channel!r}: "
            f"{err}"
        ) from err


def make_frame(
    arbitration_id: int, data: bytes, *, timestamp: float = 0.0, fd: bool = False,
    extended: bool = False,
) -> can.Message:
    """A python-can frame ready to send or log: a classic frame on a standard 11-bit id,
    or with ``fd`` a CAN-FD frame with bit-rate switch (``data`` already one of FD's
    lengths, :func:`loader_rt.fd.fd_length`), with ``extended`` a 29-bit id."""
    return can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=extended,
        is_fd=fd,
        bitrate_switch=fd,
        timestamp=timestamp,
    )


def make_remote_frame(arbitration_id: int, dlc: int, *, timestamp: float = 0.0) -> can.Message:
    """A remote (RTR) frame asking for ``dlc`` bytes on a standard 11-bit id (ODrive's
    CANSimple answers a ``Get_*`` RTR with that message)."""
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False,
                       is_remote_frame=True, dlc=dlc, timestamp=timestamp)


#: errno values that mean the transport itself is gone, not one frame lost
_GONE_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF, errno.EPIPE,
                          errno.ENOTCONN, errno.ECONNRESET, errno.ESHUTDOWN})
#: backend exception names meaning "closed" (python-can-remote's websocket)
_GONE_NAMES = frozenset({"WebsocketClosed"})


def _transport_gone(bus: can.BusABC, err: BaseException) -> bool:
    if getattr(bus, "_is_shutdown", False):
        return True
    seen: BaseException | None = err
    for _ in range(4):  # the error and the errors it wraps
        if seen is None:
            break
        if isinstance(seen, ConnectionError | EOFError):
            return True
        if type(seen).__name__ in _GONE_NAMES:
            return True
        code = getattr(seen, "error_code", None) or getattr(seen, "errno", None)
        if code in _GONE_ERRNOS:
            return True
        if isinstance(seen, ValueError) and "closed" in str(seen):  # I/O on a closed socket
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def _where(bus: can.BusABC) -> str:
    return f"CAN bus {getattr(bus, 'channel_info', type(bus).__name__)}"


def send_frame(bus: can.BusABC, frame: can.Message, timeout: float | None = None) -> None:
    """Send one frame; python-can's many error types become one of ours.

    Raises
    ------
    BusClosedError
        The transport is gone (interface down, remote server stopped, bus shut
        down): stop using this bus.
    BusSendError
        This frame was not sent (full transmit queue, timeout); later ones may be.
    """
    try:
        bus.send(frame, timeout=timeout)
    except Exception as err:  # backends raise CanError, OSError and their own types
        if _transport_gone(bus, err):
            raise BusClosedError(f"{_where(bus)} is gone: {err}") from err
        raise BusSendError(
            f"{_where(bus)}: cannot send frame 0x{frame.arbitration_id:X}: {err}"
        ) from err


def recv_frame(bus: can.BusABC, timeout: float | None = 0.0) -> can.Message | None:
    """The next received frame, or ``None`` if none arrives within ``timeout`` seconds.

    Raises
    ------
    BusClosedError
        The transport is gone.
    BusReceiveError
        Reading failed otherwise.
    """
    try:
        return bus.recv(timeout=timeout)
    except Exception as err:  # backends raise CanError, OSError and their own types
        if _transport_gone(bus, err):
            raise BusClosedError(f"{_where(bus)} is gone: {err}") from err
        raise BusReceiveError(f"{_where(bus)}: receive failed: {err}") from err


def shutdown_bus(bus: can.BusABC) -> None:
    """Shut the bus down; ``BusError`` if the backend fails (the bus counts as shut down).

    Call it after closing the log (or catch ``BusError``): a dead transport
    often fails here too, and that must not cost the record.
    """
    try:
        bus.shutdown()
    except Exception as err:  # backends raise CanError, OSError and their own types
        # mark it shut down so python-can does not warn (or retry) at garbage collection,
        # and release a network backend's socket (python-can-remote keeps it as .socket)
        with contextlib.suppress(Exception):
            can.BusABC.shutdown(bus)
        close = getattr(getattr(bus, "socket", None), "close", None)
        if callable(close):
            with contextlib.suppress(OSError):
                close()
        raise BusError(f"{_where(bus)}: shutdown failed: {err}") from err


class ContainedBus:
    """A python-can bus whose ``send``/``recv``/``shutdown`` raise only loader-rt errors.

    For code that calls ``bus.send(frame)`` and ``bus.recv(timeout)`` directly
    (the virtual loader's node): wrap the bus once, and a dead transport is a
    :class:`~loader_rt.errors.BusClosedError` instead of whatever the backend
    raises. With ``tolerate=True`` a failed send (full transmit queue) drops
    that frame and a failed read returns ``None``, each counted in
    :attr:`send_failures`/:attr:`recv_failures`, as real hardware would lose a
    frame; ``BusClosedError`` is always raised. Other attributes are the bus's.
    """

    def __init__(self, bus: can.BusABC, *, tolerate: bool = False) -> None:
        self.inner = bus
        self.tolerate = tolerate
        self.send_failures = 0
        self.recv_failures = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """:func:`send_frame`; a ``BusSendError`` is counted instead when tolerated."""
        try:
            send_frame(self.inner, msg, timeout)
        except BusSendError:
            if not self.tolerate:
                raise
            self.send_failures += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """:func:`recv_frame`; a ``BusReceiveError`` is counted (and ``None``) when tolerated."""
        try:
            return recv_frame(self.inner, timeout)
        except BusReceiveError:
            if not self.tolerate:
                raise
            self.recv_failures += 1
            return None

    def shutdown(self) -> None:
        """:func:`shutdown_bus`."""
        shutdown_bus(self.inner)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


#: Formats python-can both writes and reads back, by suffix
_LOG_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")
#: Read, but not written: python-can's SQLite writer commits from its own thread,
#: each commit an fsync, so no flush interval can bound what a SIGKILL loses
_READ_ONLY_SUFFIXES = (".db",)
#: Formats python-can can gzip (``run.asc.gz``): the text ones
_GZ_SUFFIXES = (".asc", ".csv", ".log", ".trc")
#: Size of a BLF file header (python-can writes it when the file is opened)
_BLF_HEADER_BYTES = 144
#: A SIGKILL loses at most this much frame time of a log (the durable-log bound)
DEFAULT_FLUSH_INTERVAL_S = 0.05


def _log_format(p: Path, *, writing: bool = True) -> str:
    """The format suffix of ``p`` (``.blf``, or ``.asc.gz`` ...); ``LogFormatError`` if
    python-can could not write it durably (``writing``) and read it back here."""
    suffixes = [x.lower() for x in p.suffixes]
    usable = [x for x in _LOG_SUFFIXES if not (writing and x in _READ_ONLY_SUFFIXES)]
    choices = ", ".join([*usable, *(f"{x}.gz" for x in _GZ_SUFFIXES)])
    if suffixes and suffixes[-1] == ".gz":
        inner = suffixes[-2] if len(suffixes) >= 2 else ""
        if inner not in _GZ_SUFFIXES or len(suffixes) != 2:
            raise LogFormatError(
                f"log {str(p)!r}: python-can gzips only {', '.join(_GZ_SUFFIXES)} logs named "
                "NAME.SUFFIX.gz (no other dots)"
            )
        return f"{inner}.gz"
    suffix = p.suffix.lower()
    if suffix not in _LOG_SUFFIXES:
        raise LogFormatError(
            f"unknown log format {p.suffix!r} for {str(p)!r} (use one of {choices})"
        )
    if writing and suffix in _READ_ONLY_SUFFIXES:
        raise LogFormatError(
            f"log {str(p)!r}: {suffix} logs are read, not written (python-can's SQLite writer "
            f"cannot be flushed on time); use one of {choices}"
        )
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise LogFormatError(f"log {str(p)!r}: .mf4 needs the asammdf package (pip install "
                             "asammdf), or use .blf")
    return suffix


def check_log_path(path: str | Path, *, force: bool = False) -> Path:
    """Check up front that a log can be written at ``path``; return it as a ``Path``.

    ``LogFormatError`` (one line) for a format that could not be read back, a
    missing directory, or an existing file without ``force``.
    """
    p = Path(path)
    _log_format(p)
    if not force and (p.exists() or p.is_symlink()):
        raise LogFormatError(f"log {str(p)!r} exists (use --force to overwrite it)")
    if not p.parent.is_dir():
        raise LogFormatError(f"log {str(p)!r}: no such directory {str(p.parent)!r}")
    return p


class LogWriter:
    """A python-can log writer that survives a SIGKILL to within ``flush_interval_s``.

    Every :meth:`write` checks the frame time: once ``flush_interval_s`` has
    passed since the last flush, the frames buffered in the process are handed
    to the operating system (a BLF container is closed early, a text file is
    flushed). With ``auto_flush=False`` writes never flush and the caller calls
    :meth:`maybe_flush` itself, e.g. after the frame's work so that the flush
    stays off the frame path (a BLF flush is ~0.1 ms, a gzip one ~0.9 ms: see
    ``tools/bench_logs.py``); calling it from a timer also flushes a silent bus.
    Any failure of the file raises :class:`LogWriteError`; the writer then stays
    failed and :meth:`close` only releases the file.

    Parameters
    ----------
    path
        The log file; the format is chosen by suffix (:func:`check_log_path`).
    force
        Overwrite an existing file (otherwise ``LogFormatError``).
    flush_interval_s
        Longest stretch of frame time held in the process (``> 0``).
    auto_flush
        Flush from :meth:`write` (default); ``False``: only :meth:`maybe_flush`
        and :meth:`flush` do.
    """

    def __init__(self, path: str | Path, *, force: bool = False,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 auto_flush: bool = True) -> None:
        if not flush_interval_s > 0:
            raise LogFormatError(f"flush interval must be positive, got {flush_interval_s!r}")
        self.path = check_log_path(path, force=force)
        self.format = _log_format(self.path)
        self.flush_interval_s = float(flush_interval_s)
        self.auto_flush = auto_flush
        self.frames_written = 0
        self.failed: LogWriteError | None = None
        self._last_flush_s: float | None = None
        self._closed = False
        self._blf_dated = False
        if not force:
            # claim the name atomically: a file created since the check is not overwritten
            try:
                os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            except FileExistsError:
                raise LogFormatError(
                    f"log {str(self.path)!r} exists (use --force to overwrite it)"
                ) from None
            except OSError as err:
                raise LogFormatError(f"cannot write log {str(self.path)!r}: {err.strerror}") \
                    from err
        # BLF: zlib level 1 compresses a 50 ms container 2.4x faster than python-can's
        # default level 6, to within 2 % of its size
        options = {"compression_level": 1} if self.format in (".blf", ".mf4") else {}
        # .mf4: asammdf keeps an MDF in memory until it is saved, so a killed run would
        # leave nothing; the frames go to a BLF journal beside it (durable like .blf,
        # memory flat) and close() converts it in bounded chunks (mf4_journal_path)
        target = mf4_journal_path(self.path) if self.format == ".mf4" else self.path
        if self.format == ".mf4" and not force and target.exists():
            raise LogFormatError(f"log {str(self.path)!r}: its journal {str(target)!r} exists "
                                 "(a run that did not close it? use --force to overwrite)")
        try:
            self._writer: Any = can.Logger(str(target), **options)
        except OSError as err:
            raise LogFormatError(f"cannot write log {str(self.path)!r}: {err.strerror}") from err
        try:
            self.flush()  # the file header on disk at once: killed before any frame, still a log
        except LogWriteError as err:
            self.close()
            raise LogFormatError(f"cannot write log {str(self.path)!r}: {err.__cause__}") \
                from err

    # ------------------------------------------------------------------ writing

    def _fail(self, what: str, err: BaseException) -> LogWriteError:
        reason = getattr(err, "strerror", None) or str(err)
        self.failed = LogWriteError(f"log {str(self.path)!r}: {what} failed: {reason}")
        return self.failed

    def on_message_received(self, msg: can.Message) -> None:
        """Write one python-can message (the python-can ``Listener`` interface)."""
        if self.failed is not None:
            raise LogWriteError(str(self.failed))  # a fresh one: no traceback pile-up
        if self._closed:
            raise LogWriteError(f"log {str(self.path)!r} is closed")
        try:
            self._writer.on_message_received(msg)
        except (OSError, ValueError) as err:  # ValueError: I/O on a closed file
            raise self._fail("write", err) from err
        self.frames_written += 1
        if self.auto_flush:
            self.maybe_flush(msg.timestamp)

    __call__ = on_message_received

    def write(self, arbitration_id: int, data: bytes, timestamp_s: float, *, is_rx: bool,
              channel: str | None = None, remote_dlc: int | None = None,
              fd: bool = False, extended: bool = False) -> None:
        """Write one frame (standard id; with ``remote_dlc`` a remote frame of that DLC;
        ``fd``/``extended`` as :func:`make_frame`); flush if ``flush_interval_s`` has passed."""
        self.on_message_received(_log_message(arbitration_id, data, timestamp_s, is_rx=is_rx,
                                              channel=channel, remote_dlc=remote_dlc,
                                              fd=fd, extended=extended))

    def maybe_flush(self, now_s: float) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush; ``True`` if it did.

        ``now_s`` is on the clock of the frame timestamps (only differences matter;
        a clock that goes back restarts the interval).
        """
        last = self._last_flush_s
        if last is None or now_s < last:
            self._last_flush_s = now_s
            return False
        if now_s - last < self.flush_interval_s:
            return False
        self.flush()
        self._last_flush_s = now_s
        return True

    def flush(self) -> None:
        """Hand every buffered frame to the operating system now."""
        if self.failed is not None:
            raise LogWriteError(str(self.failed))  # a fresh one: no traceback pile-up
        if self._closed:
            return
        w = self._writer
        try:
            if isinstance(w, can.BLFWriter):
                # close the open container early (python-can only does so at 128 KiB)
                w._flush()
                if not self._blf_dated and w.start_timestamp is not None:
                    # python-can writes the start time into the header only at close:
                    # a killed run's frames would count from 1970. Write it now, with the
                    # size left at the header's own (the mark of a file not yet closed)
                    end = w.file.tell()
                    w.file.seek(0)
                    w._write_header(_BLF_HEADER_BYTES)
                    w.file.seek(end)
                    self._blf_dated = True
            file = getattr(w, "file", None)
            if file is not None and not file.closed:
                file.flush()
        except (OSError, ValueError) as err:
            raise self._fail("flush", err) from err

    def close(self) -> None:
        """Finish the file (BLF header, gzip trailer) and close it.

        Raises ``LogWriteError`` if that fails; the file is released either way.
        After an earlier failure (already raised by :meth:`write`/:meth:`flush`) it
        only releases the file. Closing twice is harmless.
        """
        if self._closed:
            return
        self._closed = True
        w = self._writer
        try:
            if self.failed is None:
                w.stop()
        except (OSError, ValueError) as err:
            raise self._fail("close", err) from err
        finally:
            file = getattr(w, "file", None)
            if file is not None:
                with contextlib.suppress(OSError, ValueError):
                    file.close()
        if self.format == ".mf4":
            journal = mf4_journal_path(self.path)
            try:
                blf_to_mf4(journal, self.path)
            except (OSError, ValueError, LogFormatError) as err:
                raise self._fail(f"converting {str(journal)!r} (kept) to .mf4", err) from err
            journal.unlink()

    stop = close
    """python-can's name for :meth:`close` (a ``Listener``)."""

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def mf4_journal_path(path: Path) -> Path:
    """The BLF journal an ``.mf4`` log is written to until it is closed (``run.mf4.blf``)."""
    return path.with_name(path.name + ".blf")


#: Frames per chunk appended to the MDF while converting (asammdf writes each chunk as
#: one data block to its temporary file: memory bounded by the chunk, not the log).
MF4_CHUNK_FRAMES = 65_536


def blf_to_mf4(journal: Path, target: Path) -> int:
    """Convert the BLF ``journal`` to the MF4 file ``target`` in bounded chunks; the
    frames converted. The MDF layout is python-can's (``can.io.mf4.MF4Writer``: groups
    ``CAN_DataFrame``, ``CAN_ErrorFrame``, ``CAN_RemoteFrame``), so python-can and
    asammdf read it back; its start time is the first frame's. Written to
    ``target.tmp`` and renamed: ``target`` is never a half-written file."""
    reading = read_log(journal)
    tmp = target.with_name(target.name + ".tmp")
    frames = iter(reading)
    first = next(frames, None)
    writer = _ChunkedMF4Writer(tmp, start_s=first.timestamp if first is not None else 0.0)
    n = 0
    try:
        for msg in itertools.chain(() if first is None else (first,), frames):
            writer.on_message_received(msg)
            n += 1
        writer.stop()
    except BaseException:
        with contextlib.suppress(Exception):
            writer.file.close()
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if reading.cut is not None:
        raise LogFormatError(f"journal {str(journal)!r} is cut: {reading.cut.reason}")
    os.replace(tmp, target)
    return n


class _ChunkedMF4Writer(can.io.MF4Writer):
    """python-can's MF4 writer, data frames appended :data:`MF4_CHUNK_FRAMES` at a time
    (its own writer extends the MDF by one frame at a time: a block record each), the
    chunk's columns built at once with numpy."""

    def __init__(self, path: Path, *, start_s: float) -> None:
        super().__init__(str(path), compression_level=1)
        self._start_time = self.last_timestamp = start_s
        self._mdf.header.start_time = datetime.datetime.fromtimestamp(start_s, datetime.UTC)
        self._rows: list[tuple[float, int, int, int, int, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            super().on_message_received(msg)  # rare: python-can's own per-frame path
            return
        channel = can.util.channel2int(msg.channel)
        self.last_timestamp = max(self.last_timestamp, msg.timestamp)
        data = bytes(msg.data)
        self._rows.append((self.last_timestamp - self._start_time, channel or 0,
                           msg.arbitration_id, int(msg.is_extended_id), 0 if msg.is_rx else 1,
                           msg.dlc, data))
        if len(self._rows) == MF4_CHUNK_FRAMES:
            self._append()

    def _append(self) -> None:
        rows, n = self._rows, len(self._rows)
        if not n:
            return
        times, channel, ids, ide, direction, dlc, datas = zip(*rows, strict=True)
        chunk = np.zeros(n, dtype=can.io.mf4.STD_DTYPE)
        chunk["CAN_DataFrame.BusChannel"] = channel
        chunk["CAN_DataFrame.ID"] = ids
        chunk["CAN_DataFrame.IDE"] = ide
        chunk["CAN_DataFrame.Dir"] = direction
        chunk["CAN_DataFrame.DLC"] = dlc
        chunk["CAN_DataFrame.DataLength"] = [len(d) for d in datas]
        chunk["CAN_DataFrame.DataBytes"] = np.frombuffer(
            b"".join(d.ljust(64, b"\0") for d in datas), dtype=np.uint8).reshape(n, 64)
        self._mdf.extend(0, [(np.asarray(times, dtype="<f8"), None), (chunk, None)])
        self._rows = []

    def stop(self) -> None:
        self._append()
        super().stop()


def open_log_writer(path: str | Path, *, force: bool = False,
                    flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                    auto_flush: bool = True) -> LogWriter:
    """A durable :class:`LogWriter` chosen by the file suffix (``.blf``, ``.asc``, ``.log`` ...).

    Refuses (``LogFormatError``, one line) an existing file unless ``force``, and
    a format that could not be read back.
    """
    return LogWriter(path, force=force, flush_interval_s=flush_interval_s,
                     auto_flush=auto_flush)


#: Longest line of a text log read (a CAN FD ASC line of 64 data bytes is ~300
#: characters): a longer one is not a CAN log, and reading it would grow without bound.
MAX_LOG_LINE_BYTES = 4096
#: Largest BLF object read, and the most a BLF container may inflate to (python-can
#: and Vector write containers of 128 KiB).
MAX_BLF_OBJECT_BYTES = 16 << 20


@dataclass(frozen=True, slots=True)
class LogCut:
    """Where a log ends before its writer finished it (a crash, a copy cut short)."""

    reason: str
    """What shows the cut, e.g. ``the last line is cut short (no newline)``."""
    at_byte: int
    """Bytes of the (decompressed) log read before the cut."""


class GunzipStream(io.RawIOBase):
    """A gzip stream decompressed as it is read, losing nothing at a cut.

    ``gzip.GzipFile`` raises ``EOFError`` on a stream cut short and drops what it
    had decompressed of that read; this gives every byte the compressed bytes
    present hold, then records :attr:`cut` (a reason) and reads as the end.
    Concatenated members are read one after the other.
    """

    def __init__(self, raw: BinaryIO) -> None:
        self._raw = raw
        self._inflate = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._out = b""
        self.cut: str | None = None
        self._done = False

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        while not self._out and not self._done:
            self._more(len(view))
        n = min(len(view), len(self._out))
        view[:n] = self._out[:n]
        self._out = self._out[n:]
        return n

    def _more(self, size: int) -> None:
        inflate = self._inflate
        data = inflate.unconsumed_tail or self._raw.read(64 << 10)
        if not data:
            if not inflate.eof:
                self.cut = "the gzip stream ends early (no end-of-stream marker)"
            self._done = True
            return
        try:
            self._out = inflate.decompress(data, max(size, 64 << 10))
        except zlib.error as err:
            self.cut = f"the compressed data turns corrupt ({err})"
            self._done = True
            return
        if inflate.eof and inflate.unused_data:  # the next member
            rest = inflate.unused_data
            self._inflate = zlib.decompressobj(16 + zlib.MAX_WBITS)
            self._out += self._inflate.decompress(rest, 64 << 10)

    def close(self) -> None:
        self._raw.close()
        super().close()


class _Lines:
    """The complete lines of a binary text log, as python-can's text readers iterate them.

    Reads at most :data:`MAX_LOG_LINE_BYTES` a line (a longer one is a one-line
    ``LogFormatError``). A last line without its newline is a cut and is withheld
    from the parser; so is the rest of a gzip stream that ends early or turns corrupt.
    Tracks ASC trigger blocks (a ``Begin Triggerblock`` never ended is a cut).
    """

    def __init__(self, raw: BinaryIO, shown: str, gunzip: GunzipStream | None = None) -> None:
        self.raw, self.shown, self.gunzip = raw, shown, gunzip
        self.offset = 0
        self.lines = 0
        self.cut: LogCut | None = None
        self.open_block = False
        self.last = b""
        self.unterminated = False
        """The last line lacked its newline (handed to the parser, judged by LogReading)."""

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        line = self.readline()
        if not line:
            raise StopIteration
        return line

    def readline(self, size: int = -1) -> str:
        if self.cut is not None:
            return ""
        try:
            data = self.raw.readline(MAX_LOG_LINE_BYTES + 1)
        except EOFError:  # gzip: the stream ends before its end-of-stream marker
            self.cut = LogCut("the gzip stream ends early (no end-of-stream marker)", self.offset)
            return ""
        except (OSError, zlib.error) as err:  # gzip.BadGzipFile is an OSError
            self.cut = LogCut(f"the compressed data turns corrupt ({err})", self.offset)
            return ""
        if not data:
            if self.gunzip is not None and self.gunzip.cut is not None:
                self.cut = LogCut(self.gunzip.cut, self.offset)
            return ""
        if not data.endswith(b"\n"):
            if len(data) > MAX_LOG_LINE_BYTES:
                raise LogFormatError(f"cannot parse log {self.shown!r}: line {self.lines + 1} "
                                     f"is longer than {MAX_LOG_LINE_BYTES} bytes (not a CAN log)")
            if self.gunzip is not None and self.gunzip.cut is not None:
                self.cut = LogCut(f"{self.gunzip.cut}, within a line", self.offset)
                return ""
            # a last line without its newline: a cut, unless it parses to a whole frame
            # (some hand-made logs just lack the final newline; LogReading decides)
            self.unterminated = True
            self.offset += len(data)
            self.last = data
            return data.decode("utf-8", "replace")
        self.offset += len(data)
        self.lines += 1
        self.last = data
        head = data[:18].lower()
        if head.startswith(b"begin triggerblock"):
            self.open_block = True
        elif head.startswith(b"end triggerblock"):
            self.open_block = False
        return data.decode("utf-8", "replace")

    def close(self) -> None:
        self.raw.close()


class _BoundedBLFReader(can.BLFReader):
    """python-can's BLF reader with bounded objects and the cut found (:attr:`cut`).

    The object loop of ``BLFReader.__iter__`` with its sizes checked: an object of
    more than :data:`MAX_BLF_OBJECT_BYTES` or a container inflating beyond it is
    refused, an object cut short yields the frames it holds and is the cut, and at
    the end the header tells a file cut after it was closed (fewer bytes than its
    header's size) from one never closed (a header without size: a crashed writer).
    """

    cut: LogCut | None = None

    def __iter__(self) -> Generator[can.Message, None, None]:
        read = self.file.read
        offset = _BLF_HEADER_BYTES
        while True:
            at = offset
            head = read(_BLF_OBJ.size)
            if not head:
                break
            offset += len(head)
            header = self._object_header(head, at)
            if header is None:
                return
            size, kind = header
            body = read(size - _BLF_OBJ.size)
            offset += len(body)
            short = len(body) < size - _BLF_OBJ.size
            if not short:
                offset += len(read(size % 4))
            if kind == _BLF_CONTAINER:
                yield from self._container(body, at)
                if self.cut is not None:
                    return
            if short:
                self.cut = LogCut(f"the object at byte {at} is cut short ({len(body) + 16} of "
                                  f"{size} bytes)", at)
                return
        self.cut = self._end_cut(offset)

    def _object_header(self, head: bytes, at: int) -> tuple[int, int] | None:
        """``(size, kind)`` of the object whose header ``head`` starts at byte ``at``;
        None (and :attr:`cut` set) if the header is cut short or not a BLF object's."""
        if len(head) < _BLF_OBJ.size:
            self.cut = LogCut(f"the object header at byte {at} is cut short", at)
            return None
        signature, _, _, size, kind = _BLF_OBJ.unpack(head)
        if signature != b"LOBJ" or not _BLF_OBJ.size <= size <= MAX_BLF_OBJECT_BYTES:
            self.cut = LogCut(f"no valid BLF object at byte {at}", at)
            return None
        return size, kind

    def _container(self, body: bytes, at: int) -> Generator[can.Message, None, None]:
        """The frames of the container object at byte ``at`` (stored or zlib, inflated to
        at most :data:`MAX_BLF_OBJECT_BYTES`); a corrupt one sets :attr:`cut`."""
        if len(body) < _BLF_CONTAINER_HEAD.size:
            return
        method, _ = _BLF_CONTAINER_HEAD.unpack_from(body)
        payload = body[_BLF_CONTAINER_HEAD.size:]
        if method == _BLF_ZLIB:
            inflate = zlib.decompressobj()
            try:
                data = inflate.decompress(payload, MAX_BLF_OBJECT_BYTES)
            except zlib.error:
                self.cut = LogCut(f"the container at byte {at} is corrupt", at)
                return
            if inflate.unconsumed_tail:
                raise LogFormatError(f"BLF container at byte {at} inflates beyond "
                                     f"{MAX_BLF_OBJECT_BYTES} bytes")
            yield from self._parse_container(data)
        elif method == _BLF_STORED:
            yield from self._parse_container(payload)

    def _end_cut(self, offset: int) -> LogCut | None:
        """At the end of the objects (``offset`` bytes read): a last frame cut short, a
        file never closed (no size in its header) or cut after it was closed."""
        if len(self._tail) >= _BLF_OBJ.size:
            return LogCut("the last frame is cut short", offset)
        if self.file_size <= _BLF_HEADER_BYTES:
            return LogCut("the writer never closed the file (its header holds no size)",
                          offset)
        if self.file_size > offset:
            return LogCut(f"{offset} of the {self.file_size} bytes its header gives", offset)
        return None


class LogReading:
    """The frames of one log, in file order; after the last, :attr:`cut` says whether
    (and where) the log ended before its writer finished it.

    Read as a stream, bounded: text lines of at most :data:`MAX_LOG_LINE_BYTES`, BLF
    objects of at most :data:`MAX_BLF_OBJECT_BYTES`, ``.gz`` decompressed on the fly
    (never to a file). A cut is not an error: every frame before it is read.

    Parameters
    ----------
    path
        The log (its suffix names the format unless ``fmt`` does).
    stream
        Read this binary stream instead of opening ``path`` (standard input).
    fmt
        The format suffix (``.blf``, ``.asc.gz`` ...) if ``path`` does not say it.
    """

    def __init__(self, path: str | Path, *, stream: IO[bytes] | None = None,
                 fmt: str | None = None) -> None:
        self.path = Path(path)
        self.stream = stream
        self.fmt = fmt
        self.cut: LogCut | None = None

    def __iter__(self) -> Iterator[can.Message]:
        p, shown = self.path, str(self.path)
        if self.stream is None and not p.is_file():
            raise LogFormatError(f"cannot read log {shown!r}: no such file")
        fmt = self.fmt or _log_format(p, writing=False)
        if fmt in (".db", ".mf4"):  # whole-file formats: python-can reads them by name
            yield from self._whole(p, fmt)
            return
        raw: Any = self.stream if self.stream is not None else p.open("rb")
        try:
            gunzip = None
            if fmt.endswith(".gz"):
                gunzip = GunzipStream(raw)
                raw = io.BufferedReader(gunzip)
                fmt = fmt[:-3]
            yield from self._stream(raw, fmt, shown, gunzip)
        except LogFormatError:
            raise
        except Exception as err:  # parsers raise ValueError, struct.error, KeyError ...
            raise LogFormatError(f"cannot parse log {shown!r}: {err}") from err
        finally:
            if self.stream is None:
                raw.close()

    def _stream(self, raw: BinaryIO, fmt: str, shown: str,
                gunzip: GunzipStream | None) -> Iterator[can.Message]:
        reader_type = _TEXT_READERS.get(fmt)
        if reader_type is None:  # .blf
            try:
                blf = _BoundedBLFReader(raw)
            except (struct.error, can.io.blf.BLFParseError, EOFError, OSError) as err:
                raise LogFormatError(f"cannot parse log {shown!r}: not a BLF file "
                                     f"({err or 'shorter than a BLF file header'})") from err
            yield from blf
            self.cut = blf.cut
            return
        lines = _Lines(raw, shown, gunzip)
        frames = iter(reader_type(lines))
        whole_last = False
        while True:
            try:
                msg = next(frames)
            except StopIteration:
                break
            except Exception:  # parsers raise ValueError, IndexError ...
                if not lines.unterminated:
                    raise
                break  # the unterminated last line does not parse: the cut
            if lines.unterminated:  # the frame of the last line: whole, or the cut
                whole_last = (msg.is_remote_frame or msg.is_error_frame
                              or len(msg.data) == msg.dlc)
                if not whole_last:
                    break
            yield msg
        self.cut = lines.cut
        if self.cut is None and lines.unterminated and not whole_last:
            self.cut = LogCut("the last line is cut short (no newline)",
                              lines.offset - len(lines.last))
        if self.cut is None and lines.open_block:
            self.cut = LogCut("no End TriggerBlock: the writer never closed the file",
                              lines.offset)

    def _whole(self, p: Path, fmt: str) -> Iterator[can.Message]:
        if fmt == ".mf4" and p.stat().st_size == 0:
            journal = mf4_journal_path(p)
            where = (f"; its record is in {str(journal)!r}" if journal.exists() else "")
            raise LogFormatError(f"cannot parse log {str(p)!r}: empty (the run that wrote it "
                                 f"did not close it){where}")
        try:
            with can.LogReader(str(p)) as reader:
                yield from reader
        except Exception as err:  # parsers raise ValueError, struct.error, KeyError ...
            raise LogFormatError(f"cannot parse log {str(p)!r}: {err}") from err


_TEXT_READERS: dict[str, Any] = {".asc": can.ASCReader, ".csv": can.CSVReader,
                                 ".log": can.CanutilsLogReader, ".trc": can.TRCReader}
_BLF_OBJ = can.io.blf.OBJ_HEADER_BASE_STRUCT
_BLF_CONTAINER_HEAD = can.io.blf.LOG_CONTAINER_STRUCT
_BLF_CONTAINER = can.io.blf.LOG_CONTAINER
_BLF_ZLIB = can.io.blf.ZLIB_DEFLATE
_BLF_STORED = can.io.blf.NO_COMPRESSION


def read_log(path: str | Path, *, stream: IO[bytes] | None = None,
             fmt: str | None = None) -> LogReading:
    """Frames of a log file in any format python-can reads, in file order (a
    :class:`LogReading`: iterate it, then read its ``cut``)."""
    return LogReading(path, stream=stream, fmt=fmt)


def log_frame(
    writer: LogWriter | can.io.generic.MessageWriter,
    arbitration_id: int,
    data: bytes,
    timestamp_s: float,
    *,
    is_rx: bool,
    channel: str | None = None,
    remote_dlc: int | None = None,
    fd: bool = False,
    extended: bool = False,
) -> None:
    """Write one frame to a log writer (a :class:`LogWriter` or any python-can writer);
    ``fd``/``extended`` as :func:`make_frame` (a CAN-FD frame keeps its flags in a BLF).

    With a :class:`LogWriter` this flushes as :meth:`LogWriter.write` does and
    raises ``LogWriteError`` when the file fails.
    """
    if isinstance(writer, LogWriter):
        writer.write(arbitration_id, data, timestamp_s, is_rx=is_rx, channel=channel,
                     remote_dlc=remote_dlc, fd=fd, extended=extended)
        return
    writer.on_message_received(_log_message(arbitration_id, data, timestamp_s, is_rx=is_rx,
                                            channel=channel, remote_dlc=remote_dlc,
                                            fd=fd, extended=extended))


def _log_message(arbitration_id: int, data: bytes, timestamp_s: float, *, is_rx: bool,
                 channel: str | None, remote_dlc: int | None, fd: bool = False,
                 extended: bool = False) -> can.Message:
    """The python-can message a log records (a remote request keeps its RTR bit and DLC:
    an ODrive Get_* request is not a data frame of no bytes)."""
    if remote_dlc is not None:
        return can.Message(arbitration_id=arbitration_id, is_extended_id=False,
                           is_remote_frame=True, dlc=remote_dlc, timestamp=timestamp_s,
                           is_rx=is_rx, channel=channel)
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended,
                       is_fd=fd, bitrate_switch=fd, timestamp=timestamp_s, is_rx=is_rx,
                       channel=channel)
