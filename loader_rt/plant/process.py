"""Process faults of the virtual loader, and the hook that observes its samples.

A :data:`HaltHook` says whether the loader process is stopped at a sample instant (a
hung or SIGSTOPped loader): the sample does not happen (nothing received, integrated
or sent; frames wait on the bus), as a real stopped process takes none. A
:data:`SampleHook` sees every sample that happened. Both are given to
:class:`~loader_rt.plant.node.VirtualLoader` (``halt=``, ``after_sample=``; the fault
campaign, ``loader_rt.testing.faults``, and tests use them), never by replacing its
methods. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Halt", "HaltHook", "SampleHook"]

HaltHook = Callable[[float], bool]
"""``now_s -> True`` if the loader process is stopped at ``now_s`` (no sample)."""
SampleHook = Callable[[float], None]
"""Called with ``now_s`` after every sample the loader took."""


@dataclass(frozen=True, slots=True)
class Halt:
    """The loader process is stopped on ``[from_s, until_s)`` (``now_s``, the loader's
    clock): a hang that resumes, or for ever (``until_s = inf``, a silent loader)."""

    from_s: float
    until_s: float = math.inf

    def __call__(self, now_s: float) -> bool:
        return self.from_s <= now_s < self.until_s
