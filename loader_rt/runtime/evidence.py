"""The evidence stage: what the link received, checked and turned into the
supervision's :class:`~loader_rt.feel.supervision.Inputs` for one axis.

The link (:mod:`loader_rt.runtime.link`) says what arrived: the newest usable
state, its time, the state stream's frame times, a second sender, the protocol's
integrity verdict. This stage keeps the newest state of the axis, runs the
loader's word checks on it (:class:`loader_rt.runtime.word.StateWord`: the stream's
rate, a stuck or frozen signal, a force that is not the law sent while the loader
renders it as sent) and judges freshness (``state_timeout_s`` since it was taken).
"""

from __future__ import annotations

from loader_rt.config import Profile
from loader_rt.feel.supervision import Evidence, Inputs, Phase
from loader_rt.messages import CommandMode, LoaderState
from loader_rt.runtime.axes import AxisRuntime


class EvidenceStage:
    """Freshness and the word checks, with the profile's bounds (one per loop)."""

    def __init__(self, profile: Profile, state_period_s: float) -> None:
        self.fresh_s = profile.state_timeout_s + 1e-12  # the oldest state still fresh
        # the loader's own blends last at least fade_in_s, a smoothstep 1.5 x longer at its
        # steepest: its force is its own until then
        self.grace_s = 1.5 * profile.loader.fade_in_s + 2 * state_period_s

    def take(self, rt: AxisRuntime, now: float, *, tx_failing: bool) -> None:
        """Keep what the link received for ``rt`` this frame and check the loader's word."""
        rec = rt.rx
        word = rt.word
        for t in rec.frame_times_s:  # every frame on a state id counts for its rate
            word.frame(t)
        st = rec.state
        if st is not None:
            rt.state, rt.state_time_s = st, rec.state_time_s
            word.state(st, rec.state_time_s, rt.render.sent_laws,  # type: ignore[arg-type]
                       rendering=self._rendering(rt, st, now, tx_failing))

    def _rendering(self, rt: AxisRuntime, st: LoaderState, now: float,
                   tx_failing: bool) -> bool:
        """The loader runs our law as sent (its reported force must be one of our last
        laws): RUNNING, engaged in the commanded mode, no transition of its own under way."""
        if rt.sup.phase is not Phase.RUNNING or not st.engaged or st.mode is not rt.sup.mode:
            return False
        if st.fault or st.watchdog_latched or tx_failing:
            return False  # (a command that could not be sent is not the loader's error)
        return now - rt.render.transition_s > self.grace_s

    def inputs(self, rt: AxisRuntime, now: float, *, tx_ok: bool, stop: bool, rearm: bool,
               mode: CommandMode | None) -> Inputs:
        """The supervision's inputs for ``rt`` this frame."""
        state_time = rt.state_time_s
        if state_time is None:
            evidence, age = Evidence.ABSENT, None
        else:
            age = now - state_time
            evidence = Evidence.FRESH if age <= self.fresh_s else Evidence.STALE
        rec = rt.rx
        check, check_detail = rt.word.verdict
        # (now_s, evidence, loader, e2e_ok, tx_ok, foreign, stop, rearm, mode, state_age_s,
        # e2e_failures, check, check_detail: positional, built for every axis every frame)
        return Inputs(now, evidence, rt.state, rec.integrity_ok, tx_ok, rec.foreign, stop,
                      rearm, mode, age, rec.integrity_failures, check, check_detail)


__all__ = ["EvidenceStage"]
