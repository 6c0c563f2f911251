"""The run controller: when a run switches mode and when it stops.

It owns the mode-switch timer (``--switch-mode-at``), the run's duration and the
stop deadline (a fade-out gets ``fade_out_s + 1 s``; past it the run stops
anyway), and asks the loop through its public requests. The daemon calls
:meth:`RunController.after_frame` after every frame and :meth:`RunController.stop`
on a stop signal; nobody writes into the loop.
"""

from __future__ import annotations

from typing import Protocol

from loader_rt.messages import CommandMode


class _Loop(Protocol):
    @property
    def mode(self) -> CommandMode: ...
    @property
    def stopped(self) -> bool: ...
    def request_stop(self) -> None: ...
    def request_mode(self, mode: CommandMode, *, compensated: bool = False) -> None: ...


class RunController:
    """The mode switch, the duration and the stop deadline of one run."""

    def __init__(self, *, switch_at_s: float | None, duration_s: float | None,
                 fade_budget_s: float) -> None:
        self.switch_at_s = switch_at_s
        self.duration_s = duration_s
        self.fade_budget_s = fade_budget_s
        self.switched_at_frame: int | None = None
        """The frame at which the mode switch was requested (None: not yet)."""
        self.stop_deadline_s: float | None = None
        """Past this instant the run stops even if the fade-out has not finished."""

    def stop(self, loop: _Loop, now_s: float) -> None:
        """A stop signal (or one during start-up): fade out from now, within the budget."""
        loop.request_stop()
        self.stop_deadline_s = now_s + self.fade_budget_s

    def after_frame(self, loop: _Loop, frame: int, deadline_s: float, t_rel_s: float) -> bool:
        """Act on the run's timers after a frame at ``deadline_s`` (``t_rel_s`` since the
        run's origin); True when the run is over (every axis stopped, or the deadline)."""
        if self.switch_at_s is not None and t_rel_s >= self.switch_at_s \
                and self.switched_at_frame is None:
            other = CommandMode.GRADIENT if loop.mode is CommandMode.LEGACY else CommandMode.LEGACY
            loop.request_mode(other)
            self.switched_at_frame = frame
        if self.duration_s is not None and t_rel_s >= self.duration_s \
                and self.stop_deadline_s is None:
            loop.request_stop()
            self.stop_deadline_s = deadline_s + self.fade_budget_s
        if loop.stopped:
            return True
        return self.stop_deadline_s is not None and deadline_s > self.stop_deadline_s


__all__ = ["RunController"]
