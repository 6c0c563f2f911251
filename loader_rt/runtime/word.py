"""The loader's word, checked: what the state stream itself must satisfy.

The loader's status bits say whether it is engaged and in which mode; the E2E
receiver says whether a frame is intact and in sequence. Neither says whether the
*content* is alive and true: a hung loader can keep its counter running with frozen
values, a stuck encoder can report a constant position with a live velocity, and a
replayed block interleaved with the genuine stream passes the 4-bit counter now and
then. :class:`StateWord` checks, per axis, every state the loop uses:

- **consistency**: over the last :data:`WINDOW` state intervals, the position change
  against the trapezoidal integral of the reported velocity. A frame-rate trapezoid
  cannot integrate a loop it undersamples (a stick at 20-40 rad/s sampled at 16 Hz
  reverses between two states), so the rule is the one that holds at any sampling: a
  position that does not move (within :data:`STILL_LSB` quanta) while a steady velocity
  (one sign, no sample below half the fastest) integrates to more than :data:`MOVED_M`
  (a stuck encoder under a moving stick), or a
  position that moves by more than that while every velocity reads zero (a stuck
  velocity estimate);
- **force**: where the loader runs the law as commanded, its reported force less the
  end-stop force at the reported position is the law of one of the last commands
  sent, evaluated at the reported position and velocity, within quantisation (1 N +
  2 %), for :data:`FORCE_RUN` states in a row (axes with a dead band or a slew limit
  render something else by design and are not checked);
- **frozen**: the same state to the bit :data:`FROZEN_RUN` times in a row while the
  stick reportedly moves (it cannot then repeat its position) or while the law of the
  commands sent, at that state, moved;
- **rate**: the state id carries more than :data:`RATE_FACTOR` times the frames its
  declared period gives it (plus two) within a window of at least 8 periods and 4
  frames (every frame on the id counts, valid or not; stamped by the bus where it
  stamps, else by the frame that read it): two streams on one id, a second sender or
  a replay.

What it cannot see: a loader frozen with the stick at rest while nothing commanded
changes is indistinguishable from a stick at rest (a real sensor's noise would show
it; the loader's own watchdog and the feel computer's state timeout are the defence
there).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence

from loader_rt.feel.supervision import StateCheck
from loader_rt.messages import LoaderState

WINDOW = 4
"""State intervals of the consistency window (4 frames at 32 Hz, 16 ms at 250 Hz)."""
STILL_LSB = 2
"""Consistency: a position within this many quanta over the window has not moved."""
MOVED_M = 1e-3
"""Consistency: a motion of more than this (1 mm, 100 position quanta) is a motion."""
FORCE_RUN = 3
"""Force check: states in a row off the law before it is a fault."""
FROZEN_RUN = 3
"""Frozen check: identical states in a row (while they cannot be) before it is a fault."""
RATE_FACTOR = 1.5
"""Rate check: frames on the state id above this many times the declared rate."""

POSITION_LSB_M = 1e-5
VELOCITY_LSB_M_PER_S = 1e-4
"""The DBC resolutions of LoaderState (``dbc/control_loader.dbc``)."""

Law3 = tuple[float, float, float]
"""``(K, b, F)``: the loader renders ``K x + b x' + F`` (a legacy force is ``(0, 0, F)``)."""


class StateWord:
    """The checks of one axis's state stream (see the module docstring).

    Parameters
    ----------
    state_period_s
        The period at which the loop uses states (the newest of each frame, or every
        state period if longer).
    id_period_s
        The state id's declared period (the loader sends a state this often).
    stop_force
        The end-stop force at a position (the plant's rule, for the force check).
    check_force
        False for axes whose loader law is not the plain ``K x + b x' + F`` (dead band,
        slew limit).
    """

    __slots__ = ("_arrivals", "_force_run", "_history", "_last", "_law_hi", "_law_lo",
                 "_same", "check", "check_force", "detail", "id_period_s", "period_s",
                 "rate_check", "rate_detail", "rate_limit", "rate_window_s", "stop_force")

    def __init__(self, state_period_s: float, id_period_s: float,
                 stop_force: Callable[[float], float], *, check_force: bool = True,
                 frame_period_s: float | None = None) -> None:
        self.period_s = state_period_s
        self.id_period_s = id_period_s
        self.rate_window_s = max(8 * id_period_s, 4 * (frame_period_s or state_period_s))
        """The rate check's window."""
        self.rate_limit = RATE_FACTOR * self.rate_window_s / id_period_s + 2
        self.stop_force = stop_force
        self.check_force = check_force
        self._arrivals: deque[float] = deque(maxlen=int(self.rate_limit) + 2)
        self._history: deque[tuple[float, float, float]] = deque(maxlen=WINDOW + 1)
        self._last: LoaderState | None = None
        self._same = 0
        self._law_lo = self._law_hi = 0.0
        """The range of the law sent, at the state, over the run of identical states."""
        self._force_run = 0
        self.check: StateCheck | None = None
        """The content verdict of the newest state (None: it passed)."""
        self.detail = ""
        self.rate_check: StateCheck | None = None
        """The rate verdict of the state id (None: within its period)."""
        self.rate_detail = ""

    @property
    def verdict(self) -> tuple[StateCheck | None, str]:
        """What failed (a rate failure first: it is a second sender), and its detail."""
        if self.rate_check is not None:
            return self.rate_check, self.rate_detail
        return self.check, self.detail

    def reset(self) -> None:
        """Forget the content history (after a gap in the stream: the next states start
        a new window)."""
        self._history.clear()
        self._last = None
        self._same = 0
        self._force_run = 0
        self.check, self.detail = None, ""

    # ------------------------------------------------------------------ the rate

    def frame(self, t_s: float) -> None:
        """A frame arrived on the state id at ``t_s`` (its bus stamp), valid or not."""
        arrivals = self._arrivals
        arrivals.append(t_s)
        window = self.rate_window_s
        while arrivals[0] <= t_s - window + 1e-9:
            arrivals.popleft()
        n = len(arrivals)
        if n > self.rate_limit:
            self.rate_check = StateCheck.OVERRATE
            self.rate_detail = (f"{n} or more frames in {window * 1e3:.0f} ms, declared every "
                                f"{self.id_period_s * 1e3:g} ms")
            return
        self.rate_check, self.rate_detail = None, ""

    # ------------------------------------------------------------------ the content

    def state(self, st: LoaderState, t_s: float, laws: Sequence[Law3], *,
              rendering: bool) -> None:
        """Check the usable state ``st`` received at ``t_s``.

        ``laws``: the last commands sent, newest last; ``rendering``: the loader runs
        the commanded law now (engaged in the commanded mode, no transition of its own
        under way), so its force must be one of them.
        """
        x, v = st.position_m, st.velocity_m_per_s
        self.check, self.detail = None, ""
        self._consistency(x, v, t_s)
        self._frozen(st, laws)
        if self.check is None and self.check_force:
            self._force(st, laws, rendering)
        self._last = st

    def _consistency(self, x: float, v: float, t_s: float) -> None:
        h = self._history
        if h and t_s - h[-1][0] > (WINDOW + 1) * self.period_s:
            h.clear()  # a gap: the window starts again
        h.append((t_s, x, v))
        if len(h) <= WINDOW:
            return
        xs = [p[1] for p in h]
        spread = max(xs) - min(xs)
        still = spread <= STILL_LSB * POSITION_LSB_M + 1e-12
        if not still and spread <= MOVED_M:
            return  # it moved, a little: neither signature (the common case at rest too)
        vs = [p[2] for p in h]
        if still:
            # a steady motion (every sample one sign, none below half the fastest): what
            # a stuck encoder under a moving stick shows; an oscillation the states
            # undersample can alias to a still position, but not with a steady velocity
            if not (all(v > 0.0 for v in vs) or all(v < 0.0 for v in vs)):
                return
            speeds = [abs(v) for v in vs]
            if min(speeds) < 0.5 * max(speeds):
                return
        elif not all(abs(v) <= VELOCITY_LSB_M_PER_S + 1e-12 for v in vs):
            return  # it moved and says so
        integral = 0.0
        period = self.period_s
        prev = h[0]
        for cur in list(h)[1:]:
            dt = period * max(1, round((cur[0] - prev[0]) / period))
            integral += 0.5 * (prev[2] + cur[2]) * dt
            prev = cur
        if not still or abs(integral) > MOVED_M:
            dx = h[-1][1] - h[0][1]
            span = h[-1][0] - h[0][0]
            self.check = StateCheck.INCONSISTENT
            self.detail = (f"position moved {dx * 1e3:+.2f} mm, velocity integrates to "
                           f"{integral * 1e3:+.2f} mm over {span * 1e3:.0f} ms")

    def _frozen(self, st: LoaderState, laws: Sequence[Law3]) -> None:
        x, v = st.position_m, st.velocity_m_per_s
        law_now = _law_at(laws[-1], x, v) if laws else 0.0
        if st != self._last:
            self._same = 0
            self._law_lo = self._law_hi = law_now
            return
        self._same += 1
        self._law_lo = min(self._law_lo, law_now)
        self._law_hi = max(self._law_hi, law_now)
        if self._same + 1 < FROZEN_RUN:
            return
        moving = abs(v) * self.period_s > 3 * POSITION_LSB_M
        swing = self._law_hi - self._law_lo
        commanded = swing > 1.0 + 0.02 * max(abs(self._law_lo), abs(self._law_hi))
        if moving or commanded:
            self.check = StateCheck.FROZEN
            why = (f"velocity {v:+.3f} m/s" if moving
                   else f"the law sent moved {swing:.1f} N")
            self.detail = f"{self._same + 1} identical states while {why}"

    def _force(self, st: LoaderState, laws: Sequence[Law3], rendering: bool) -> None:
        if not rendering or not laws:
            self._force_run = 0
            return
        x, v = st.position_m, st.velocity_m_per_s
        law_force = st.force_n - self.stop_force(x)
        best = math.inf
        for k, b, f in laws:  # the residual against the nearest of the last laws sent
            r = law_force - (k * x + b * v + f)
            if abs(r) < abs(best):
                best = r
        tolerance = 1.0 + 0.02 * abs(law_force)
        if abs(best) <= tolerance:
            self._force_run = 0
            return
        self._force_run += 1
        if self._force_run >= FORCE_RUN:
            self.check = StateCheck.FORCE
            self.detail = (f"{law_force:+.1f} N rendered, {law_force - best:+.1f} N commanded, "
                           f"{self._force_run} states in a row")


def _law_at(law: Law3, x: float, v: float) -> float:
    k, b, f = law
    return k * x + b * v + f


__all__ = ["FORCE_RUN", "FROZEN_RUN", "MOVED_M", "RATE_FACTOR", "STILL_LSB", "WINDOW",
           "StateWord"]
