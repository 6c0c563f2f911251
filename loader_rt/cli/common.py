"""Argument helpers shared by the subcommands (argv parsing lives only in cli/)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from loader_rt.errors import ConfigError

MAX_DURATION_S = 1e9
"""Longest ``--duration`` (about 32 years): time stays a float with sub-microsecond
resolution (its spacing at 1e9 s is 0.12 us), and a longer run is a typo."""


def _number(name: str, text: str, *, low: float, low_open: bool,
            max_value: float | None, why: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(value) or (value <= low if low_open else value < low):
        wanted = "positive" if low == 0 and low_open else f">= {low:g}"
        raise argparse.ArgumentTypeError(f"{name} must be {wanted}, got {text!r}")
    if max_value is not None and value > max_value:
        reason = f" ({why})" if why else ""
        raise argparse.ArgumentTypeError(f"{name} must be at most {max_value:g}{reason}, "
                                         f"got {text!r}")
    return value


def positive_float(name: str, *, max_value: float | None = None, why: str = "",
                   min_value: float = 0.0) -> Callable[[str], float]:
    """An argparse ``type=`` that accepts a finite float above ``min_value`` (default
    positive) and at most ``max_value``, naming ``name`` (and ``why`` the limit)."""

    def convert(text: str) -> float:
        return _number(name, text, low=min_value, low_open=min_value == 0.0,
                       max_value=max_value, why=why)

    return convert


def non_negative_float(name: str, *, max_value: float | None = None,
                       why: str = "") -> Callable[[str], float]:
    """An argparse ``type=`` that accepts a finite float in ``[0, max_value]``, naming ``name``."""

    def convert(text: str) -> float:
        return _number(name, text, low=0.0, low_open=False, max_value=max_value, why=why)

    return convert


def bounded_int(name: str, *, min_value: int = 1, max_value: int | None = None,
                why: str = "") -> Callable[[str], int]:
    """An argparse ``type=`` for an integer in ``[min_value, max_value]``, naming ``name``."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < min_value:
            raise argparse.ArgumentTypeError(f"{name} must be at least {min_value}, "
                                             f"got {text!r}")
        if max_value is not None and value > max_value:
            reason = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(f"{name} must be at most {max_value}{reason}, "
                                             f"got {text!r}")
        return value

    return convert


def duration_arg(name: str = "--duration") -> Callable[[str], float]:
    """``positive_float`` up to :data:`MAX_DURATION_S`."""
    return positive_float(name, max_value=MAX_DURATION_S,
                          why="about 32 years: a longer run is a typo")


def require(condition: bool, message: str) -> None:
    """Raise ``ConfigError(message)`` unless ``condition``."""
    if not condition:
        raise ConfigError(message)


# ---------------------------------------------------------------- naming the bus
BUS_HINT = ("name the bus with -i INTERFACE -c CHANNEL (e.g. -i socketcan -c can0, "
            "-i remote -c ws://127.0.0.1:54701, -i virtual -c NAME for an in-process bus)")
"""How to name a bus, for error messages and ``--help``."""


def bus_named(args: argparse.Namespace) -> bool:
    """True if ``-i`` or ``-c`` was given (python-can's arguments default to absent)."""
    values = vars(args)
    return values.get("interface") is not None or values.get("channel") is not None


def require_named_bus(args: argparse.Namespace, command: str, *,
                      default_named: bool = False) -> None:
    """Refuse to guess a bus: ``ConfigError`` unless ``-i`` names one (or the profile does).

    python-can would fall back to ``~/.canrc``, ``can.ini`` or ``CAN_*`` variables,
    and loader-rt's own default is a private in-process bus: either way a
    command could watch or drive a bus nobody chose. loader-rt opens exactly
    the bus it is told (STYLE.md), so a command without one stops here with a
    one-line error saying how to name one.

    Parameters
    ----------
    args
        Parsed arguments with python-can's bus arguments.
    command
        Subcommand name, for the message.
    default_named
        True if the command's configuration already names a bus (e.g. a
        profile's ``[bus]`` table given explicitly, or ``--sim``): ``-c`` alone then
        picks a channel of that bus's interface. Otherwise ``-c`` without ``-i`` is
        refused too (python-can would pick the interface).
    """
    values = vars(args)
    if values.get("interface") is None and values.get("channel") is not None \
            and not default_named:
        # python-can would open its default interface (virtual: an in-process bus no
        # loader can answer on) or one from ~/.canrc: the channel alone names nothing
        raise ConfigError(f"-c {values['channel']} without -i: name the interface too "
                          f"(e.g. -i socketcan -c {values['channel']}, -i virtual -c NAME "
                          "for an in-process bus)")
    if bus_named(args) or default_named:
        return
    raise ConfigError(f"no CAN bus given ({command} opens only a bus it is told): "
                      f"{BUS_HINT}; python-can's ~/.canrc, can.ini and CAN_* variables "
                      "are not used")


def tell_the_truth_about_bus_help(parser: argparse.ArgumentParser, *,
                                  without: str = "refuses to start",
                                  channel: str | None = None) -> None:
    """Replace python-can's ``-i`` help ("fall back to configuration files"), which
    is not what loader-rt does, by what it does: ``without`` says what happens
    when no bus is named; ``channel`` replaces the ``-c`` help if given."""
    for action in parser._actions:  # argparse has no public way to edit a help text
        if action.dest == "channel" and channel is not None:
            action.help = channel
        if action.dest == "interface":
            action.help = (f"python-can interface of the bus. Without -i/-c the command "
                           f"{without}; python-can's ~/.canrc, can.ini and CAN_* "
                           "variables are ignored (a bus is opened only as named)")
