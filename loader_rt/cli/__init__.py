"""The ``loader-rt`` command: one module per subcommand.

Each subcommand module exposes ``register(subparsers) -> None``; the parser it
adds sets ``func`` to a callable ``(args) -> int``. Any :class:`LoaderError`
(or ``ValueError`` from argument conversion) becomes a one-line message on
stderr and exit code 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from loader_rt import __version__
from loader_rt.errors import LoaderError
from loader_rt.runtime.signals import ignore

# Subcommand modules in help order. A module that is not present in this
# build is skipped, so the command keeps working while parts are developed.
SUBCOMMANDS = ("run", "plant", "analyze", "monitor", "bench")

SUMMARIES = {
    "run": "run the feel computer (the daemon); --sim for the built-in closed-loop simulation",
    "plant": "run the virtual loader (plant model of the control-loading servo) on a CAN bus",
    "analyze": "sampled-data analysis of the feel loop (the 1977 Langley paper)",
    "monitor": "frame-timing monitor: periods, loss, timeouts, E2E, loop latency, bus load",
    "bench": "benchmarks: scheduler wake latency, per-frame cost, simulation speed",
}
"""Each subcommand's line in ``loader-rt --help`` (its module's parser uses it too), so
the top-level help and an unknown command need none of the modules."""


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump), exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line (the first non-option word), if known."""
    for word in argv:
        if word == "--":
            return None
        if not word.startswith("-"):
            return word if word in SUBCOMMANDS else None
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``loader-rt`` parser.

    Given ``argv`` naming a subcommand, only that subcommand's module is imported
    (start-up cost: ``run`` does not import the monitor's terminal view, the
    analysis charts ...); given ``argv`` naming none (``--help``, no or an unknown
    command), none is: the subcommands are listed from :data:`SUMMARIES`. Without
    ``argv`` every module registers its whole parser.
    """
    parser = Parser(
        prog="loader-rt",
        description="Real-time control-loader service: feel computer, virtual loader, analysis.",
    )
    parser.add_argument("--version", action="version", version=f"loader-rt {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="show tracebacks instead of one-line errors"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = _command_of(argv) if argv is not None else None
    if argv is not None and wanted is None:
        for name in SUBCOMMANDS:
            sub.add_parser(name, help=SUMMARIES[name])
        return parser
    for name in (wanted,) if wanted else SUBCOMMANDS:
        try:
            module = importlib.import_module(f"loader_rt.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"loader_rt.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


class StartUpStop(KeyboardInterrupt):
    """SIGTERM or SIGHUP before the subcommand took its signals over (``args[0]``: the
    signal's name): ends like SIGINT, exit code 130, no traceback."""


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def ignore_stop_signals() -> None:
    """From here on SIGINT, SIGTERM and SIGHUP change nothing (a result is decided);
    outside the main thread (no handlers there) nothing to do."""
    if threading.current_thread() is not threading.main_thread():
        return
    ignore(_STOP_SIGNALS)


def _stop_at_start_up(signum: int, frame: object) -> None:
    ignore_stop_signals()  # one stop: the next signal of a storm cannot interrupt the exit
    raise StartUpStop(signal.Signals(signum).name)


_START_UP: dict[signal.Signals, Any] = {**dict.fromkeys(_STOP_SIGNALS, _stop_at_start_up),
                                        signal.SIGUSR1: signal.SIG_IGN}
"""Until a subcommand installs its own handlers: SIGINT, SIGTERM and SIGHUP end start-up
(exit 130, nothing engaged; ``plant``: exit 0), SIGUSR1 (the daemon's re-arm) is ignored."""

_INTERRUPTED = {"run": "during start-up: stopped before the bus was opened, nothing engaged"}
"""What an interrupt (exit 130) means, per subcommand (default: ``interrupted``)."""


def main(argv: Sequence[str] | None = None, *, restore_signals: bool = True) -> int:
    """The ``loader-rt`` command; returns its exit code.

    With ``restore_signals`` (a call from Python) the signal handlers found are put
    back at the end; without (:func:`entry`, the process), SIGINT, SIGTERM and
    SIGHUP are ignored from the end on: a signal after the result cannot change
    the exit code or kill the process with its default action.
    """
    previous: dict[signal.Signals, Any] = {}
    main_thread = threading.current_thread() is threading.main_thread()
    try:
        if main_thread:  # inside the try: a signal between two of these is a start-up stop
            for sig, handler in _START_UP.items():
                previous[sig] = signal.signal(sig, handler)
        return _main(argv)
    except KeyboardInterrupt as stop:  # a stop signal before the subcommand took over
        name = stop.args[0] if isinstance(stop, StartUpStop) and stop.args else "SIGINT"
        command = _command_of(list(sys.argv[1:] if argv is None else argv))
        print(f"loader-rt{' ' + command if command else ''}: {name} "
              f"{_INTERRUPTED.get(command or '', 'interrupted')}", file=sys.stderr)
        return 130
    finally:
        if main_thread and not restore_signals:
            ignore_stop_signals()
        else:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def entry() -> None:
    """The console script and ``python -m loader_rt``: :func:`main` as a process."""
    sys.exit(main(restore_signals=False))


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help, --version, or a one-line usage error
        return int(exit_.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (LoaderError, ValueError) as err:
        if args.debug:
            raise
        print(f"loader-rt {args.command}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    entry()
