"""The only module that imports python-can.

Buses are opened exactly as configured: python-can's implicit configuration
(``~/.canrc``, ``CAN_*`` environment variables) is ignored, because a daemon
must open the bus it was told to and no other.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import can.cli

from loader_rt.config import BusConfig
from loader_rt.errors import BusError, LogFormatError

Bus = can.BusABC
Frame = can.Message

__all__ = [
    "Bus",
    "Frame",
    "add_bus_arguments",
    "bus_config_from_args",
    "log_frame",
    "make_frame",
    "open_bus",
    "open_log_writer",
    "read_log",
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
    if "data_bitrate" in values:
        kwargs["data_bitrate"] = values["data_bitrate"]
    return BusConfig(
        interface=values.get("interface", default.interface),
        channel=str(values.get("channel", default.channel)),
        bitrate=int(values.get("bitrate", default.bitrate)),
        fd=bool(values.get("fd", default.fd)),
        kwargs=tuple(sorted(kwargs.items())),
    )


def open_bus(config: BusConfig, **extra: Any) -> can.BusABC:
    """Open the bus described by ``config``; ``BusError`` with the reason if it fails."""
    kwargs: dict[str, Any] = dict(config.kwargs)
    kwargs.update(extra)
    if config.interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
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
    arbitration_id: int, data: bytes, *, timestamp: float = 0.0, fd: bool = False
) -> can.Message:
    """A python-can frame (standard 11-bit id) ready to send or log."""
    return can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=False,
        is_fd=fd,
        timestamp=timestamp,
    )


_LOG_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc", ".txt")


def open_log_writer(path: str | Path) -> can.io.generic.MessageWriter:
    """A python-can writer chosen by the file suffix (``.blf``, ``.asc``, ``.log`` ...)."""
    p = Path(path)
    if p.suffix.lower() not in _LOG_SUFFIXES:
        raise LogFormatError(
            f"unknown log format {p.suffix!r} for {str(p)!r} "
            f"(use one of {', '.join(_LOG_SUFFIXES)})"
        )
    try:
        return can.Logger(str(p))
    except OSError as err:
        raise LogFormatError(f"cannot write log {str(p)!r}: {err.strerror}") from err


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of a log file in any format python-can reads, in file order."""
    p = Path(path)
    if not p.is_file():
        raise LogFormatError(f"cannot read log {str(p)!r}: no such file")
    if p.suffix.lower() not in _LOG_SUFFIXES:
        raise LogFormatError(
            f"unknown log format {p.suffix!r} for {str(p)!r} "
            f"(use one of {', '.join(_LOG_SUFFIXES)})"
        )
    try:
        with can.LogReader(str(p)) as reader:
            yield from reader
    except LogFormatError:
        raise
    except Exception as err:  # parsers raise ValueError, struct.error, KeyError ...
        raise LogFormatError(f"cannot parse log {str(p)!r}: {err}") from err


def log_frame(
    writer: can.io.generic.MessageWriter,
    arbitration_id: int,
    data: bytes,
    timestamp_s: float,
    *,
    is_rx: bool,
    channel: str | None = None,
) -> None:
    """Write one frame to a python-can log writer."""
    msg = can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=False,
        timestamp=timestamp_s,
        is_rx=is_rx,
        channel=channel,
    )
    writer.on_message_received(msg)
