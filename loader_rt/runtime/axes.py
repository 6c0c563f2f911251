"""The loop's record of one axis, by concern: the supervision, the link's reception,
the loader's word, the command stage's render state, the trace."""

from __future__ import annotations

from dataclasses import dataclass, field

from loader_rt.feel import compensated as comp
from loader_rt.feel.computer import FeelParams, FeelState, FlightCondition
from loader_rt.feel.supervision import AxisSupervision, Phase
from loader_rt.messages import Axis, LoaderState
from loader_rt.runtime.commands import AxisRender
from loader_rt.runtime.link import AxisReception
from loader_rt.runtime.trace import Trace
from loader_rt.runtime.word import StateWord


@dataclass(slots=True)
class AxisRuntime:
    """Everything the loop tracks for one axis."""

    axis: Axis
    params: FeelParams
    sup: AxisSupervision
    """The supervision state machine's state (``loader_rt.feel.supervision``)."""
    word: StateWord
    """The checks of the loader's state stream (``loader_rt.runtime.word``)."""
    rx: AxisReception
    """What the link receives for this axis (its counters and this frame's evidence)."""
    render: AxisRender = field(default_factory=AxisRender)
    """What the command stage sent and what the loader renders of it."""
    trace: Trace = field(default_factory=Trace)
    state: LoaderState | None = None
    """The newest usable loader state."""
    state_time_s: float | None = None
    """When it was received (loop clock, corrected by the bus stamp's age)."""
    condition: FlightCondition | None = None
    """This frame's flight condition (with a flight model)."""

    @property
    def phase(self) -> Phase:
        return self.sup.phase

    @property
    def gain(self) -> float:
        return self.sup.gain

    def stop_force_n(self, x_m: float) -> float:
        """The end stop's force at ``x_m`` (the loader's law, as the word checks use it)."""
        return self.word.stop_force(x_m)

    # read-only views for the metrics, the report and the tests
    @property
    def feel(self) -> FeelState:
        return self.render.feel

    @property
    def laws(self) -> comp.LawTable | None:
        return self.render.laws

    @property
    def sent(self) -> tuple[float, float, float] | None:
        return self.render.sent

    @property
    def last_rendered_n(self) -> float:
        return self.render.last_rendered_n

    @property
    def foreign(self) -> int:
        return self.rx.foreign_count

    @property
    def stale(self) -> int:
        return self.rx.stale_count

    @property
    def superseded(self) -> int:
        return self.rx.superseded_count


__all__ = ["AxisRuntime"]
