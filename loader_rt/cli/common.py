"""Argument helpers shared by the subcommands (argv parsing lives only in cli/)."""

from __future__ import annotations

import argparse
import math

from loader_rt.errors import ConfigError


def positive_float(name: str):  # type: ignore[no-untyped-def]
    """An argparse ``type=`` that accepts a finite positive float, naming ``name``."""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {text!r}")
        return value

    return convert


def non_negative_float(name: str):  # type: ignore[no-untyped-def]
    """An argparse ``type=`` that accepts a finite float >= 0, naming ``name``."""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value) or value < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text!r}")
        return value

    return convert


def require(condition: bool, message: str) -> None:
    """Raise ``ConfigError(message)`` unless ``condition``."""
    if not condition:
        raise ConfigError(message)
