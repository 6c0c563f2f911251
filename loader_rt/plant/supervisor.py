"""Engage, mode, transitions, watchdog and latched safe state of one loaded axis.

Pure (no clock, no I/O): the bus node calls it with decoded commands, the current
time, the law force rendered now and the stick state, and reads back the
:class:`~loader_rt.plant.dynamics.Drive` to render and the status bits to report.

Behaviour (brief section 7, plus what a real loader must do to be safe):

- Disengaged: passive (loader law force 0; hardware damping, stops and friction remain).
  Commands are stored but not rendered.
- **Transitions** (:func:`take_over`, one rule for all of them): ``ENGAGE`` (the first
  time, after ``REARM``, or a mode switch by a ``Control`` ``NONE`` carrying another
  mode), the latch to the safe law and an accepted ``DISENGAGE`` start from the force
  rendered now and reach the new law at the bounded rate of
  :mod:`loader_rt.transition`: the blend starts from the new law shifted by the
  constant force ``offset = force_now - new(x, v)`` and the smoothstep removes the
  offset, so the force at the stick changes at most ``max_force_rate_n_per_s`` and, for
  a spring law, the spring's centre travels from where the stick is held to its design
  centre at most ``centring_speed_m_per_s`` (a held or released stick follows it no
  faster). It lasts at least ``fade_in_s`` (engage, mode switch), ``latch_fade_s``
  (latch; 0.2 s if that is 0) or ``disengage_fade_s`` (disengage). A host that sends
  the full law at a displaced stick is rendered as a ramp, never a step.
- ``DISENGAGE``: ``engaged`` is False at once (no watchdog, stored commands no longer
  rendered) and the law force ramps from its present value to passive; a
  ``DISENGAGE`` while more than ``disengage_force_limit_n`` of law force is rendered is
  refused as implausible. The feel computer always fades its force out before it
  disengages, so the fade makes one frame harmless, and a DISENGAGE under load is
  refused (one forged or corrupt Control frame cannot take the force away).
- Watchdog, armed only while engaged: no command of the engaged mode
  (``ForceCmd`` in legacy, ``GradientCmd`` in gradient mode) for ``watchdog_timeout_s``,
  or ``e2e_failure_limit`` consecutive E2E failures (CRC, counter, length) on this axis's
  frames, *latches* the safe state: a centring spring ``safe_gradient_n_per_m`` with
  ``safe_damping_n_s_per_m``, taken over from the present force (a transition, above).
  Reported as ``watchdog_latched`` (plus ``fault`` for E2E), ``engaged`` False.
- Latched: every command is ignored (and counted) and stored commands are forgotten,
  until ``REARM`` clears the latch (the safe spring stays) and a later ``ENGAGE``
  takes over from the safe spring to the newest command.

The contract's plausibility rules (what real loader hardware must check as well,
because CRC8 passes a random payload 1 time in 256):

- a gradient command needs ``0 <= K <= max_gradient_n_per_m``,
  ``0 <= b <= max_damping_n_s_per_m`` and ``|F_ff| <=`` the axis force limit; a
  force command ``|F| <=`` the force limit; a centre ``|x0| <=`` the travel;
- gradient mode, engaged: a ``GradientCmd`` or ``GradientCentre`` whose command-induced
  force step at the present stick state (the new law's force minus the force of the
  law targeted now, both at the present ``x``, ``x'``; a refresh during a blend is no
  step) exceeds ``max_force_rate_n_per_s * dt`` plus an allowance is rejected, ``dt``
  the time since the last accepted command of that kind (at most
  ``watchdog_timeout_s``), the allowance 2 N of quantisation plus
  ``|K_new - K_old| |x'| 2 dt`` (a host's blend computed from a state one frame old):
  a host that tries to step the force is refused, one that ramps it is not;
- legacy mode, engaged: a ``ForceCmd`` that differs from the force being rendered by
  more than ``command_step_limit_n`` is rejected (a force command's step also holds the
  feel law's own response to the stick's motion, which the loader cannot separate from
  the host's intent, so its bound is a step, not a rate);
- a ``DISENGAGE`` under more than ``disengage_force_limit_n`` of law force (above);
- rejected commands are counted (``implausible``, the reason in
  ``last_implausible``); ``implausible_limit`` consecutive ones latch the fault;
- a frame on this loader's own state id is a second sender: the fault latches at
  once (``foreign_sender``);
- a stored command of the other mode is used on a mode switch only if it is
  younger than the watchdog timeout (a stale command is never rendered).
"""

from __future__ import annotations

import math

from loader_rt.config import AxisConfig, LoaderConfig
from loader_rt.messages import (
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    ForceCommand,
    GradientCommand,
)
from loader_rt.plant.dynamics import PASSIVE, Drive, Law
from loader_rt.transition import smoothstep_s, transition_rate_n_per_s

Command = ForceCommand | GradientCommand | CentreCommand | ControlCommand

_DEFAULT_SAFE_FADE_S = 0.2
"""The latch's transition lasts at least this when ``latch_fade_s`` is 0."""
QUANTISATION_ALLOWANCE_N = 2.0
"""The gradient force-rate rule's allowance for the commands' DBC quantisation."""


def take_over(target: Law, now_s: float, force_now_n: float, x_m: float, v_m_per_s: float,
              *, dead_band_m: float, max_force_rate_n_per_s: float,
              centring_speed_m_per_s: float, min_s: float) -> Drive:
    """The drive of a transition to ``target`` from ``force_now_n`` rendered at ``now_s``.

    A spring or damper target (``K > 0`` or ``b > 0``) is blended in from itself shifted
    by the constant force ``offset = force_now_n - target(x_m, v_m_per_s)`` (the same
    ``K``, ``b``, centre and dead band, ``F + offset``): the smoothstep of start to
    target is then exactly the target with the offset decaying, a spring centre that
    travels from where the stick is to its design centre. A force target (``K = b = 0``)
    starts from the force ``force_now_n``. Either way the blend starts at
    ``force_now_n`` (no step) and lasts :func:`~loader_rt.transition.smoothstep_s` of
    the offset at :func:`~loader_rt.transition.transition_rate_n_per_s` of ``K`` (at
    least ``min_s``), so its force rate stays within that rate.
    """
    offset = force_now_n - target.value_n(x_m, v_m_per_s, dead_band_m)
    k, b = target.gradient_n_per_m, target.damping_n_s_per_m
    if k == 0.0 and b == 0.0:
        start = Law.force(force_now_n)
    else:
        start = Law(k, b, target.centre_m, target.force_n + offset, target.dead_band)
    rate = transition_rate_n_per_s(k, max_force_rate_n_per_s, centring_speed_m_per_s)
    return Drive(target=target, start=start, fade_start_s=now_s,
                 fade_s=smoothstep_s(offset, rate, min_s))


def _same_law(a: Law, b: Law) -> bool:
    """``a`` and ``b`` are the same floats (``==`` would also match ``0.0`` and ``-0.0``)."""
    if a is b:
        return True
    for x, y in ((a.gradient_n_per_m, b.gradient_n_per_m),
                 (a.damping_n_s_per_m, b.damping_n_s_per_m),
                 (a.centre_m, b.centre_m), (a.force_n, b.force_n)):
        if x != y or math.copysign(1.0, x) != math.copysign(1.0, y):
            return False
    return a.dead_band == b.dead_band


class AxisSupervisor:
    """Command handling and safety logic of one axis (see the module docstring).

    Parameters
    ----------
    loader
        Watchdog, fade and safe-state settings.
    mode
        Initial command mode (the profile's).
    axis
        The axis hardware, for the force and travel limits of the plausibility
        rules (default: the force limit of a default axis, no travel check).
    """

    def __init__(self, loader: LoaderConfig, mode: CommandMode, *,
                 axis: AxisConfig | None = None) -> None:
        self.loader = loader
        self.force_limit_n = axis.force_limit_n if axis is not None else 500.0
        self.travel_m = axis.travel_m if axis is not None else math.inf
        self.dead_band_m = axis.dead_band_m if axis is not None else 0.0
        self.mode = mode
        self.engaged = False
        self.latched = False
        self.fault = False
        self.drive = Drive()
        self.force_cmd_n: float | None = None
        self.gradient_cmd: tuple[float, float, float] | None = None
        self.centre_m = 0.0
        self.last_command_s: float | None = None
        self.e2e_failures = 0
        """Consecutive E2E failures on this axis's frames."""
        self.ignored = 0
        """Commands ignored while latched."""
        self.implausible = 0
        """Commands rejected by the plausibility rules."""
        self.implausible_run = 0
        """Consecutive implausible commands."""
        self.last_implausible = ""
        """Why the latest implausible command was rejected."""
        self.force_cmd_s = -math.inf
        self.gradient_cmd_s = -math.inf
        self.centre_cmd_s = -math.inf
        """Times of the latest accepted command of each kind."""
        self.latch_reason = ""

    # ------------------------------------------------------------------ laws

    def target_law(self) -> Law:
        """The law the stored commands ask for in the present mode."""
        if self.mode is CommandMode.LEGACY:
            return PASSIVE if self.force_cmd_n is None else Law.force(self.force_cmd_n)
        if self.gradient_cmd is None:
            return PASSIVE
        k, b, ff = self.gradient_cmd
        return Law.gradient(k, b, self.centre_m, ff)

    def safe_law(self) -> Law:
        """The latched safe state: a soft, well-damped centring spring."""
        return Law.spring(self.loader.safe_gradient_n_per_m, self.loader.safe_damping_n_s_per_m)

    def _transition(self, target: Law, now_s: float, force_now_n: float, x_m: float,
                    v_m_per_s: float, min_s: float) -> None:
        """Take over to ``target`` from what is rendered now (:func:`take_over`)."""
        lc = self.loader
        self.drive = take_over(target, now_s, force_now_n, x_m, v_m_per_s,
                               dead_band_m=self.dead_band_m,
                               max_force_rate_n_per_s=lc.max_force_rate_n_per_s,
                               centring_speed_m_per_s=lc.centring_speed_m_per_s, min_s=min_s)

    def _retarget(self) -> None:
        d = self.drive
        g = self.gradient_cmd
        if g is not None and self.mode is not CommandMode.LEGACY:
            # the stored gradient command is the law rendered already (what _same_law of
            # target_law() finds, without building the Law): a refresh, nothing to do
            t = d.target
            k, b, ff = g
            x0, copysign = self.centre_m, math.copysign
            if (t.dead_band is True and k == t.gradient_n_per_m and b == t.damping_n_s_per_m
                    and x0 == t.centre_m and ff == t.force_n
                    and copysign(1.0, k) == copysign(1.0, t.gradient_n_per_m)
                    and copysign(1.0, b) == copysign(1.0, t.damping_n_s_per_m)
                    and copysign(1.0, x0) == copysign(1.0, t.centre_m)
                    and copysign(1.0, ff) == copysign(1.0, t.force_n)):
                return
        target = self.target_law()
        if not _same_law(target, d.target):  # (a refresh of the same command: same drive)
            self.drive = Drive(target, d.start, d.fade_start_s, d.fade_s)

    def _latch(self, now_s: float, force_now_n: float, reason: str, *, fault: bool,
               x_m: float = 0.0, v_m_per_s: float = 0.0) -> None:
        self.latched = True
        self.fault = fault
        self.engaged = False
        self.latch_reason = reason
        self.force_cmd_n = None
        self.gradient_cmd = None
        fade = self.loader.latch_fade_s if self.loader.latch_fade_s > 0 else _DEFAULT_SAFE_FADE_S
        self._transition(self.safe_law(), now_s, force_now_n, x_m, v_m_per_s, fade)

    # ------------------------------------------------------------------ inputs

    def plausible(self, msg: Command, force_now_n: float, x_m: float, v_m_per_s: float,
                  now_s: float = math.inf) -> str:
        """Why ``msg`` is implausible at ``now_s`` (empty if it is not): the contract's
        rules (``force_now_n``: law force rendered now; ``x_m``, ``v_m_per_s``: the stick)."""
        if isinstance(msg, ForceCommand):
            return self._force_plausible(msg, force_now_n)
        if isinstance(msg, GradientCommand):
            return self._gradient_plausible(msg, x_m, v_m_per_s, now_s)
        if isinstance(msg, CentreCommand):
            return self._centre_plausible(msg, x_m, v_m_per_s, now_s)
        lc = self.loader
        if (msg.request is ControlRequest.DISENGAGE
                and not abs(force_now_n) <= lc.disengage_force_limit_n):
            return (f"DISENGAGE under {force_now_n:+.1f} N of law force "
                    f"(at most {lc.disengage_force_limit_n:g} N)")
        return ""

    def _force_plausible(self, msg: ForceCommand, force_now_n: float) -> str:
        limit = self.force_limit_n
        if not abs(msg.force_n) <= limit:
            return f"force {msg.force_n:g} N beyond {limit:g} N"
        if self.engaged and self.mode is CommandMode.LEGACY:
            step = msg.force_n - force_now_n
            if not abs(step) <= self.loader.command_step_limit_n:
                return f"force step {step:+.1f} N"
        return ""

    def _gradient_plausible(self, msg: GradientCommand, x_m: float, v_m_per_s: float,
                            now_s: float) -> str:
        lc, limit = self.loader, self.force_limit_n
        k, b, ff = msg.gradient_n_per_m, msg.damping_n_s_per_m, msg.offset_force_n
        if not 0.0 <= k <= lc.max_gradient_n_per_m:
            return f"gradient {k:g} N/m outside 0..{lc.max_gradient_n_per_m:g}"
        if not 0.0 <= b <= lc.max_damping_n_s_per_m:
            return f"damping {b:g} N s/m outside 0..{lc.max_damping_n_s_per_m:g}"
        if not abs(ff) <= limit:
            return f"offset force {ff:g} N beyond {limit:g} N"
        if self._gradient_engaged() and (k, b, ff) != self.gradient_cmd:  # (a refresh: no step)
            return self._rate_step(Law.gradient(k, b, self.centre_m, ff),
                                   now_s - self.gradient_cmd_s, x_m, v_m_per_s)
        return ""

    def _centre_plausible(self, msg: CentreCommand, x_m: float, v_m_per_s: float,
                          now_s: float) -> str:
        if not abs(msg.centre_m) <= self.travel_m:
            return f"centre {msg.centre_m:g} m beyond the travel"
        g = self.gradient_cmd
        if self._gradient_engaged() and g is not None and msg.centre_m != self.centre_m:
            return self._rate_step(Law.gradient(g[0], g[1], msg.centre_m, g[2]),
                                   now_s - self.centre_cmd_s, x_m, v_m_per_s)
        return ""

    def _gradient_engaged(self) -> bool:
        return self.engaged and self.mode is CommandMode.GRADIENT

    def _rate_step(self, new: Law, dt_s: float, x_m: float, v_m_per_s: float) -> str:
        """The gradient-mode force-rate rule: why ``new`` steps the force of the law
        targeted now too far for ``dt_s`` since the last command of its kind (or "")."""
        lc = self.loader
        old = self.drive.target
        dbm = self.dead_band_m
        step = new.value_n(x_m, v_m_per_s, dbm) - old.value_n(x_m, v_m_per_s, dbm)
        dt = min(max(dt_s, 0.0), lc.watchdog_timeout_s)
        allowed = (lc.max_force_rate_n_per_s * dt + QUANTISATION_ALLOWANCE_N
                   + abs(new.gradient_n_per_m - old.gradient_n_per_m) * abs(v_m_per_s) * 2.0 * dt)
        if not abs(step) <= allowed:
            return (f"force step {step:+.1f} N in {dt * 1e3:.1f} ms (at most {allowed:.1f} N) "
                    f"at x = {x_m * 1e3:.1f} mm")
        return ""

    def command(self, msg: Command, now_s: float, force_now_n: float,
                x_m: float = 0.0, v_m_per_s: float = 0.0) -> None:
        """Apply a decoded command at ``now_s`` (``force_now_n``: law force rendered now,
        ``x_m``, ``v_m_per_s``: the stick state, for the plausibility rules)."""
        if not self.latched and not self._accept(msg, now_s, force_now_n, x_m, v_m_per_s):
            return
        if self.latched:
            if isinstance(msg, ControlCommand) and msg.request is ControlRequest.REARM:
                self.latched = False
                self.fault = False
                self.e2e_failures = 0
                self.latch_reason = ""
            else:
                self.ignored += 1
            return
        if isinstance(msg, ForceCommand):
            self.force_cmd_n = msg.force_n
            self.force_cmd_s = now_s
            self._stored(CommandMode.LEGACY, now_s)
        elif isinstance(msg, GradientCommand):
            self.gradient_cmd = (msg.gradient_n_per_m, msg.damping_n_s_per_m, msg.offset_force_n)
            self.gradient_cmd_s = now_s
            self._stored(CommandMode.GRADIENT, now_s)
        elif isinstance(msg, CentreCommand):
            self.centre_m = msg.centre_m
            self.centre_cmd_s = now_s
            if self._gradient_engaged():
                self._retarget()
        else:
            self._control(msg, now_s, force_now_n, x_m, v_m_per_s)

    def _accept(self, msg: Command, now_s: float, force_now_n: float, x_m: float,
                v_m_per_s: float) -> bool:
        """The plausibility rules on ``msg``: count a rejected one (and latch the fault
        after ``implausible_limit`` in a row); True if it passes."""
        why = self.plausible(msg, force_now_n, x_m, v_m_per_s, now_s)
        if not why:
            self.implausible_run = 0
            return True
        self.implausible += 1
        self.implausible_run += 1
        self.last_implausible = why
        if self.implausible_run >= self.loader.implausible_limit:
            self._latch(now_s, force_now_n, f"{self.implausible_run} implausible commands ({why})",
                        fault=True, x_m=x_m, v_m_per_s=v_m_per_s)
        return False

    def _stored(self, mode: CommandMode, now_s: float) -> None:
        """A command of ``mode`` was stored: it feeds the watchdog and is rendered if
        ``mode`` is the present one."""
        if self.mode is mode:
            self.last_command_s = now_s
            if self.engaged:
                self._retarget()

    def _control(self, msg: ControlCommand, now_s: float, force_now_n: float, x_m: float,
                 v_m_per_s: float) -> None:
        fade_in_s = self.loader.fade_in_s
        if msg.request is ControlRequest.ENGAGE:
            if self.engaged and msg.mode is self.mode:
                return  # keep-alive
            self._forget_stale(msg.mode, now_s)
            self.mode = msg.mode
            self.engaged = True
            self.last_command_s = now_s
            self._transition(self.target_law(), now_s, force_now_n, x_m, v_m_per_s, fade_in_s)
        elif msg.request is ControlRequest.DISENGAGE:
            # (accepted: at most disengage_force_limit_n rendered, see plausible)
            self.engaged = False
            self.last_command_s = None
            if not _same_law(self.drive.target, PASSIVE):  # (already fading out: keep it)
                self._transition(PASSIVE, now_s, force_now_n, x_m, v_m_per_s,
                                 self.loader.disengage_fade_s)
        elif msg.request is ControlRequest.NONE and msg.mode is not self.mode:
            self._forget_stale(msg.mode, now_s)
            self.mode = msg.mode
            if self.engaged:
                self.last_command_s = now_s
                self._transition(self.target_law(), now_s, force_now_n, x_m, v_m_per_s,
                                 fade_in_s)

    def _forget_stale(self, mode: CommandMode, now_s: float) -> None:
        """Drop a stored command of ``mode`` older than the watchdog timeout."""
        timeout = self.loader.watchdog_timeout_s
        if mode is CommandMode.LEGACY and now_s - self.force_cmd_s > timeout:
            self.force_cmd_n = None
        if mode is CommandMode.GRADIENT and now_s - self.gradient_cmd_s > timeout:
            self.gradient_cmd = None

    def foreign_sender(self, now_s: float, force_now_n: float, where: str, x_m: float,
                       v_m_per_s: float) -> None:
        """A frame arrived on this loader's own state id: somebody else speaks for it
        (``x_m``, ``v_m_per_s``: the stick state, for the latch's take-over)."""
        if not self.latched:
            self._latch(now_s, force_now_n, f"second sender on {where}", fault=True,
                        x_m=x_m, v_m_per_s=v_m_per_s)

    def frame_error(self, now_s: float, force_now_n: float, x_m: float,
                    v_m_per_s: float) -> None:
        """An E2E check failed on a frame addressed to this axis."""
        self.e2e_failures += 1
        if (self.engaged and not self.latched
                and self.e2e_failures >= self.loader.e2e_failure_limit):
            self._latch(now_s, force_now_n, f"{self.e2e_failures} consecutive E2E failures",
                        fault=True, x_m=x_m, v_m_per_s=v_m_per_s)

    def frame_ok(self) -> None:
        """A frame addressed to this axis passed its E2E checks."""
        self.e2e_failures = 0

    def watchdog_due_s(self) -> float:
        """When the command watchdog runs out (engaged, no fresh command since the last
        one of the engaged mode); ``inf`` while it is not armed."""
        last = self.last_command_s
        if not self.engaged or self.latched or last is None:
            return math.inf
        return last + (self.loader.watchdog_timeout_s - 1e-12)

    def watchdog_expired(self, now_s: float) -> bool:
        """True if the command watchdog has run out at ``now_s``."""
        return now_s >= self.watchdog_due_s()

    def tick(self, now_s: float, force_now_n: float, x_m: float, v_m_per_s: float) -> None:
        """Watchdog check at a loader sample: latch the safe state if it ran out."""
        if self.watchdog_expired(now_s) and self.last_command_s is not None:
            self._latch(now_s, force_now_n,
                        f"no command for {now_s - self.last_command_s:.3f} s", fault=False,
                        x_m=x_m, v_m_per_s=v_m_per_s)
