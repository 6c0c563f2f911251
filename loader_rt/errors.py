"""One error root for loader-rt.

Each subclass also inherits the builtin it refines (as python-can does with
``CanTimeoutError(CanError, TimeoutError)``), so callers can catch either.
The CLI turns any :class:`LoaderError` into a one-line message and exit code 2.
"""

from __future__ import annotations


class LoaderError(Exception):
    """Root of every error loader-rt raises on purpose."""


class ConfigError(LoaderError, ValueError):
    """A configuration value or command-line argument is invalid.

    The message names the offending key or argument and what it must be.
    """


class AnalysisError(LoaderError, ArithmeticError):
    """The sampled-data analysis could not produce a result (e.g. no damping
    in the searched range reaches the requested damping ratio)."""


class StabilityError(LoaderError, RuntimeError):
    """A configuration is predicted to be unstable and was refused."""


class BusError(LoaderError, OSError):
    """A CAN bus could not be opened, read or written."""


class CodecError(LoaderError, ValueError):
    """Base of the frame-level decode/encode errors (see ``loader_rt.codec``)."""


class LogFormatError(LoaderError, ValueError):
    """A CAN log file could not be read (unknown format, unreadable, corrupt)."""


class BusClosedError(BusError, ConnectionError):
    """The CAN transport is gone (interface down, python-can-remote server stopped,
    bus already shut down): no further frame can be sent or received."""


class BusSendError(BusError):
    """One frame could not be sent (e.g. a full transmit queue); the bus may recover."""


class BusReceiveError(BusError):
    """Reading from the bus failed, but the transport is not known to be gone."""


class LogWriteError(LoaderError, OSError):
    """A CAN log could not be written or closed (disk full, I/O error, closed file)."""


class DriveRefusedError(LoaderError, RuntimeError):
    """A drive refused its configuration at start-up (nothing engaged): the drive, the
    object and the drive's answer named in one line."""
