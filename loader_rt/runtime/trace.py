"""Per-frame traces of one axis for the run report: a preallocated head window."""

from __future__ import annotations

from array import array


class Trace:
    """Per-frame samples of one axis for the run summary: the first ``capacity`` frames.

    ``capacity = 0`` keeps nothing (the real daemon, whose summary needs no trace).
    Three preallocated ``array('d')`` rows (8 bytes a value; a store is a plain
    item assignment, several times cheaper than a numpy element's). A head window,
    not a ring: the step response the summary identifies is at the start of a run,
    so a run longer than the window keeps it and counts the frames after it in
    :attr:`dropped`.
    """

    __slots__ = ("_n", "_rows", "capacity", "dropped")

    def __init__(self, capacity: int = 0) -> None:
        self.capacity = capacity
        self._rows = tuple(array("d", bytes(8 * capacity)) for _ in range(3))
        self._n = 0
        self.dropped = 0

    def add(self, t: float, x: float, f: float) -> None:
        i = self._n
        if i < self.capacity:
            rt, rx, rf = self._rows
            rt[i] = t
            rx[i] = x
            rf[i] = f
            self._n = i + 1
        elif self.capacity:
            self.dropped += 1

    def _ordered(self, row: int) -> list[float]:
        return self._rows[row][:self._n].tolist()

    @property
    def time_s(self) -> list[float]:
        return self._ordered(0)

    @property
    def position_m(self) -> list[float]:
        return self._ordered(1)

    @property
    def command_n(self) -> list[float]:
        return self._ordered(2)


__all__ = ["Trace"]
