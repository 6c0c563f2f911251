"""The command stage: a supervision decision and the feel computer's output -> one
:class:`~loader_rt.runtime.link.AxisCommand` per axis (no wire format here).

What the decision asks for (feel law, safe law or none; its gain; control
requests; a blend where the law changes) becomes the law ``K x + b x' + F`` the
loader is to render (``K (x - x0)`` folded into ``F``; a legacy force is
``(0, 0, F)``), from the newest state. A take-over (ENGAGE, a recovery, a mode
switch) streams the new law plus the offset that makes its force the force found,
removed at the transition rate (:mod:`loader_rt.transition`) over ``fade_in_s`` at
least; the offset is held until the loader confirms the engage. After the link
queued the command, :meth:`CommandStage.rendered` records what the loader renders
(the last law sent when the link held one back).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

from loader_rt.analysis.compensated import AxisDesigns
from loader_rt.config import AxisConfig, Profile
from loader_rt.feel import compensated as comp
from loader_rt.feel.computer import FeelOutput, FeelParams, FeelState, FlightCondition, step
from loader_rt.feel.supervision import Decision, Law, Phase
from loader_rt.messages import Axis, CommandMode, ControlRequest, LoaderState
from loader_rt.runtime.link import AxisCommand
from loader_rt.transition import ramp_step_n, transition_rate_n_per_s


@dataclass(slots=True)
class AxisRender:
    """What the loop commands one axis and what the loader renders of it."""

    feel: FeelState = field(default_factory=FeelState)
    last_output: FeelOutput | None = None
    blend_offset_n: float = 0.0
    blend_rate_n_per_s: float = 0.0
    sent: tuple[float, float, float] | None = None
    """What the loader renders now: (K, b, F) of the last command; K = b = 0 for a force."""
    sent_laws: deque[tuple[float, float, float]] = field(
        default_factory=lambda: deque(maxlen=3))
    """The last three laws sent (the force check allows for a state a frame or two old)."""
    transition_s: float = -math.inf
    """When the law last changed by a transition (blend, mode switch, engage)."""
    last_rendered_n: float = 0.0
    applied_n: float = 0.0
    """The force command queued last: the force applied during the next frame."""
    laws: comp.LawTable | None = None
    """Compensated mode: the designs for every local gradient (made at start-up)."""
    comp_state: comp.CompensatedState | None = None
    """Compensated mode: the law's history (None: seed it at the next frame)."""


class AxisView(Protocol):
    """What the command stage reads of one axis this frame (the loop's axis record)."""

    @property
    def axis(self) -> Axis: ...
    @property
    def params(self) -> FeelParams: ...
    @property
    def state(self) -> LoaderState | None: ...
    @property
    def state_time_s(self) -> float | None: ...
    @property
    def condition(self) -> FlightCondition | None: ...
    def stop_force_n(self, x_m: float) -> float:
        """The end stop's force at ``x_m`` (a found force excludes it)."""
        ...


class CommandStage:
    """The law of every decision, and the take-over blends (one per loop)."""

    def __init__(self, profile: Profile, *, blend_s: float) -> None:
        self.loader = profile.loader
        self.period_s = profile.period_s
        self.state_timeout_s = profile.state_timeout_s
        self.blend_s = blend_s
        """A take-over or blend lasts at least this (``loader.fade_in_s``)."""

    def command(self, r: AxisRender, a: AxisView, d: Decision, phase: Phase, now: float, *,
                compensated: bool) -> AxisCommand:
        """The command of decision ``d`` in ``phase`` (the supervision's new phase; the
        blend's offset stepped first)."""
        if r.blend_offset_n and phase is not Phase.ENGAGING:
            # a take-over holds its offset until the loader confirms the engage
            r.blend_offset_n = ramp_step_n(r.blend_offset_n, r.blend_rate_n_per_s,
                                           self.period_s)
        law, mode = d.law, d.mode
        if law is Law.NONE:
            return AxisCommand(a.axis, mode, law, 0.0, 0.0, 0.0, 0.0, d.control, d.blend)
        k, b, f = self._law(r, a, d, compensated)
        x, v = _stick(a.state)
        if d.blend:
            self._start_blend(r, self._found_n(r, a, now) - (k * x + b * v + f),
                              self._law_gradient(r, d), now)
        f += r.blend_offset_n
        centre = 0.0
        if mode is CommandMode.LEGACY:
            limit = a.params.force_limit_n
            f = max(-limit, min(limit, f))
            r.applied_n = f
        else:
            # the loader renders K (x - x0) + b x' + F_ff: F here has -K x0 folded in
            out = r.last_output
            centre = out.centre_m if law is Law.FEEL and out is not None else 0.0
        return AxisCommand(a.axis, mode, law, k, b, f, centre, d.control, d.blend)

    @staticmethod
    def rendered(r: AxisRender, a: AxisView, cmd: AxisCommand, kept: bool) -> float | None:
        """Record what the loader renders after ``cmd`` (``kept`` False: the link held the
        law back, the loader keeps the last one); the rendered force, None without a law."""
        rendered = None
        if cmd.law is not Law.NONE:
            k, b, f = cmd.k_n_per_m, cmd.b_n_s_per_m, cmd.f_n
            if not kept:
                k, b, f = r.sent if r.sent is not None else (k, b, f)
            r.sent = (k, b, f)
            r.sent_laws.append(r.sent)
            x, v = _stick(a.state)
            rendered = r.last_rendered_n = k * x + b * v + f
        if cmd.control is ControlRequest.DISENGAGE:
            r.sent = None
        return rendered

    def _law(self, r: AxisRender, a: AxisView, d: Decision,
             compensated: bool) -> tuple[float, float, float]:
        """``(K, b, F)`` of the law at gain: the loader renders ``K x + b x' + F``
        (``K (x - x0)`` folded into ``F``; a legacy force is ``(0, 0, F)``)."""
        g = d.gain
        if d.law is Law.SAFE:
            lc = self.loader
            r.comp_state = None
            return g * lc.safe_gradient_n_per_m, g * lc.safe_damping_n_s_per_m, 0.0
        assert a.state is not None, "the feel law needs a fresh state (supervision rule)"
        x, v = a.state.position_m, a.state.velocity_m_per_s
        r.feel, out = step(a.params, r.feel, x, v, a.condition)
        r.last_output = out
        if d.mode is CommandMode.LEGACY and compensated and r.laws is not None:
            law = r.laws.law_at(a.params, x)
            applied = r.applied_n
            if r.comp_state is None:  # switched on: continue from what is rendered now
                r.comp_state = comp.seed(law, a.params, x, v)
                applied = rendered_now(r, a.state)
            r.comp_state, c_out = comp.step(law, a.params, r.comp_state, x, v, applied)
            return 0.0, 0.0, g * c_out.force_n
        r.comp_state = None
        if d.mode is CommandMode.LEGACY:
            return 0.0, 0.0, g * out.force_n
        k = g * out.gradient_n_per_m
        return k, g * out.damping_n_s_per_m, g * out.offset_force_n - k * out.centre_m

    def _law_gradient(self, r: AxisRender, d: Decision) -> float:
        """The local spring gradient of the law ``d`` streams (the transition rate's K)."""
        if d.law is Law.SAFE:
            return d.gain * self.loader.safe_gradient_n_per_m
        out = r.last_output
        return d.gain * out.gradient_n_per_m if out is not None else 0.0

    def _found_n(self, r: AxisRender, a: AxisView, now: float) -> float:
        """The law force the loader renders now, as a take-over finds it: its own word
        (the reported force less the end stop's) while its state is fresh (about zero for
        a passive loader, its safe spring's when latched, what is left of a ramp of its
        own); else the law we sent, at the last state."""
        st = a.state
        if st is not None and a.state_time_s is not None and \
                now - a.state_time_s <= self.state_timeout_s + 1e-12:
            limit = a.params.force_limit_n
            found = st.force_n - a.stop_force_n(st.position_m)
            return max(-limit, min(limit, found))
        return rendered_now(r, st)

    def _start_blend(self, r: AxisRender, offset_n: float, gradient_n_per_m: float,
                     now: float) -> None:
        """Start the law ``offset_n`` away from it (the force found), removed at the
        transition rate (``loader_rt.transition``), over ``blend_s`` at least."""
        if not math.isfinite(offset_n):
            offset_n = 0.0
        lc = self.loader
        rate = transition_rate_n_per_s(gradient_n_per_m, lc.max_force_rate_n_per_s,
                                       lc.centring_speed_m_per_s)
        if self.blend_s > 0:
            rate = min(rate, abs(offset_n) / self.blend_s)
        r.blend_offset_n = offset_n
        r.blend_rate_n_per_s = rate
        r.transition_s = now


def law_table(axis: AxisConfig, designs: AxisDesigns | None, period_s: float) -> comp.LawTable:
    """The compensated law table of ``axis``: the guard's designs when given (made once at
    start-up), else designed here (the same designs,
    :func:`loader_rt.analysis.compensated.design_axis`)."""
    if designs is not None:
        return comp.LawTable.from_designs(designs)
    return comp.LawTable.for_axis(axis, period_s)


def _stick(state: LoaderState | None) -> tuple[float, float]:
    return (state.position_m, state.velocity_m_per_s) if state else (0.0, 0.0)


def rendered_now(r: AxisRender, state: LoaderState | None) -> float:
    """The force the loader renders now under the last command sent."""
    if r.sent is None:
        return 0.0
    k, b, f = r.sent
    if state is None:
        return f
    return k * state.position_m + b * state.velocity_m_per_s + f


__all__ = ["AxisRender", "AxisView", "CommandStage", "law_table", "rendered_now"]
