"""The run's CAN log: every frame the run sends and receives, and what happens when
the log cannot be written (a full disk, an I/O error).

A failed write is said once, raises an event, and the run goes on without the log
(``--log-failure continue``) or fades out (``stop``, exit 4): the pilot's stick
never depends on a disk.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from loader_rt.bus import log_frame, open_log_writer
from loader_rt.errors import LogWriteError
from loader_rt.runtime.wire import FrameSink as Sink


class RunLog:
    """The log writer of one run (or none) and its frame sinks.

    ``tally`` (the metrics' bus load) sees every frame too; ``on_failure`` is called
    once with the error when a write fails.
    """

    def __init__(self, path: Path | None, *, force: bool, tally: Sink | None,
                 on_failure: Callable[[LogWriteError], None]) -> None:
        self.path = path
        self._force = force
        self._tally = tally
        self._on_failure = on_failure
        self.writer: Any = None
        self.failure: str | None = None
        self.frames = 0

    def open(self) -> None:
        if self.path is not None:
            self.writer = open_log_writer(self.path, force=self._force)

    def sink(self, channel: str, *, epoch_s: float = 0.0) -> Sink | None:
        """Where every frame goes: the metrics' tally (at ``t``) and the log (at
        ``epoch_s + t``: a simulated run's log starts at the wall-clock time it started,
        not in 1970), labelled ``channel``."""
        tally = self._tally
        if self.writer is None:
            return tally

        def sink(arb_id: int, data: bytes, t: float, is_rx: bool, /,
                 remote_dlc: int | None = None, fd: bool = False,
                 extended: bool = False) -> None:
            if tally is not None:  # the metrics' bus load
                tally(arb_id, data, t, is_rx, remote_dlc=remote_dlc)
            writer = self.writer
            if writer is None or self.failure is not None:
                return
            try:
                log_frame(writer, arb_id, data, epoch_s + t, is_rx=is_rx, channel=channel,
                          remote_dlc=remote_dlc, fd=fd, extended=extended)
                self.frames += 1
            except LogWriteError as err:
                self.failure = str(err)
                self._on_failure(err)

        return sink

    def close(self) -> str | None:
        """Finish the log (the record first: a dead transport often fails its shutdown
        too); a warning's text if that failed and no failure was said before."""
        if self.writer is None:
            return None
        try:
            self.writer.stop()
        except LogWriteError as err:
            if self.failure is None:
                return str(err)
        return None


__all__ = ["RunLog"]
