"""Engage, mode, fade-in, watchdog and latched safe state of one loaded axis.

Pure (no clock, no I/O): the bus node calls it with decoded commands and the
current time, and reads back the :class:`~loader_rt.plant.dynamics.Drive` to render
and the status bits to report.

Behaviour (brief section 7, plus what a real loader must do to be safe):

- Disengaged: passive (loader law force 0; hardware damping, stops and friction remain).
  Commands are stored but not rendered.
- ``ENGAGE``: the commanded law is blended in from the present drive over
  ``fade_in_s`` (smoothstep, no force step). The mode comes with the request.
- ``DISENGAGE``: passive at once.
- Watchdog, armed only while engaged: no command of the engaged mode
  (``ForceCmd`` in legacy, ``GradientCmd`` in gradient mode) for ``watchdog_timeout_s``,
  or ``e2e_failure_limit`` consecutive E2E failures (CRC, counter, length) on this axis's
  frames, *latches* the safe state: a centring spring ``safe_gradient_n_per_m`` with
  ``safe_damping_n_s_per_m``, faded in from the present law over ``fade_in_s`` (0.2 s if
  ``fade_in_s`` is 0). Reported as ``watchdog_latched`` (plus ``fault`` for E2E),
  ``engaged`` False.
- Latched: every command is ignored (and counted) and stored commands are forgotten,
  until ``REARM`` clears the latch (the safe spring stays) and a later ``ENGAGE``
  fades from the safe spring to the newest command.

The contract's plausibility rules (what real loader hardware must check as well,
because CRC8 passes a random payload 1 time in 256):

- a gradient command needs ``0 <= K <= max_gradient_n_per_m``,
  ``0 <= b <= max_damping_n_s_per_m`` and ``|F_ff| <=`` the axis force limit; a
  force command ``|F| <=`` the force limit; a centre ``|x0| <=`` the travel;
- a command for the engaged mode whose force at the present stick state differs
  from the force being rendered by more than ``command_step_limit_n`` is rejected
  (no stick slams in one frame, whoever sent it);
- rejected commands are counted (``implausible``); ``implausible_limit``
  consecutive ones latch the fault;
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

Command = ForceCommand | GradientCommand | CentreCommand | ControlCommand

_DEFAULT_SAFE_FADE_S = 0.2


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
        self.force_cmd_s = -math.inf
        self.gradient_cmd_s = -math.inf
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

    def _fade_to(self, target: Law, now_s: float, force_now_n: float, fade_s: float) -> None:
        # Blend from what is rendered now: the present law if it is steady, or the
        # present force frozen if a fade is still running (both are continuous at now_s).
        d = self.drive
        start = d.target if not d.fading(now_s, now_s + 1e-12) and d.alpha(now_s) >= 1.0 \
            else Law.force(force_now_n)
        self.drive = Drive(target=target, start=start, fade_start_s=now_s, fade_s=fade_s)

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

    def _latch(self, now_s: float, force_now_n: float, reason: str, *, fault: bool) -> None:
        self.latched = True
        self.fault = fault
        self.engaged = False
        self.latch_reason = reason
        self.force_cmd_n = None
        self.gradient_cmd = None
        fade = self.loader.fade_in_s if self.loader.fade_in_s > 0 else _DEFAULT_SAFE_FADE_S
        self._fade_to(self.safe_law(), now_s, force_now_n, fade)

    # ------------------------------------------------------------------ inputs

    def plausible(self, msg: Command, force_now_n: float, x_m: float, v_m_per_s: float) -> str:
        """Why ``msg`` is implausible (empty if it is not): the contract's rules."""
        limit = self.force_limit_n
        if isinstance(msg, ForceCommand):
            if not abs(msg.force_n) <= limit:
                return f"force {msg.force_n:g} N beyond {limit:g} N"
            if self.engaged and self.mode is CommandMode.LEGACY:
                step = msg.force_n - force_now_n
                if not abs(step) <= self.loader.command_step_limit_n:
                    return f"force step {step:+.1f} N"
        elif isinstance(msg, GradientCommand):
            k, b, ff = msg.gradient_n_per_m, msg.damping_n_s_per_m, msg.offset_force_n
            lc = self.loader
            if not 0.0 <= k <= lc.max_gradient_n_per_m:
                return f"gradient {k:g} N/m outside 0..{lc.max_gradient_n_per_m:g}"
            if not 0.0 <= b <= lc.max_damping_n_s_per_m:
                return f"damping {b:g} N s/m outside 0..{lc.max_damping_n_s_per_m:g}"
            if not abs(ff) <= limit:
                return f"offset force {ff:g} N beyond {limit:g} N"
            if self.engaged and self.mode is CommandMode.GRADIENT:
                # Law.gradient(k, b, x0, ff).value_n(x, v, 0.0), the same floats, no Law
                new = k * x_m + b * v_m_per_s + (ff - k * self.centre_m)
                step = new - force_now_n
                if not abs(step) <= lc.command_step_limit_n:
                    return f"force step {step:+.1f} N at x = {x_m * 1e3:.1f} mm"
        elif isinstance(msg, CentreCommand) and not abs(msg.centre_m) <= self.travel_m:
            return f"centre {msg.centre_m:g} m beyond the travel"
        return ""

    def command(self, msg: Command, now_s: float, force_now_n: float,
                x_m: float = 0.0, v_m_per_s: float = 0.0) -> None:
        """Apply a decoded command at ``now_s`` (``force_now_n``: law force rendered now,
        ``x_m``, ``v_m_per_s``: the stick state, for the plausibility rules)."""
        if not self.latched and not isinstance(msg, ControlCommand):
            why = self.plausible(msg, force_now_n, x_m, v_m_per_s)
            if why:
                self.implausible += 1
                self.implausible_run += 1
                if self.implausible_run >= self.loader.implausible_limit:
                    self._latch(now_s, force_now_n,
                                f"{self.implausible_run} implausible commands ({why})",
                                fault=True)
                return
            self.implausible_run = 0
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
            if self.mode is CommandMode.LEGACY:
                self.last_command_s = now_s
                if self.engaged:
                    self._retarget()
        elif isinstance(msg, GradientCommand):
            self.gradient_cmd = (msg.gradient_n_per_m, msg.damping_n_s_per_m, msg.offset_force_n)
            self.gradient_cmd_s = now_s
            if self.mode is CommandMode.GRADIENT:
                self.last_command_s = now_s
                if self.engaged:
                    self._retarget()
        elif isinstance(msg, CentreCommand):
            self.centre_m = msg.centre_m
            if self.engaged and self.mode is CommandMode.GRADIENT:
                self._retarget()
        else:
            self._control(msg, now_s, force_now_n)

    def _control(self, msg: ControlCommand, now_s: float, force_now_n: float) -> None:
        if msg.request is ControlRequest.ENGAGE:
            if self.engaged and msg.mode is self.mode:
                return  # keep-alive
            self._forget_stale(msg.mode, now_s)
            self.mode = msg.mode
            self.engaged = True
            self.last_command_s = now_s
            self._fade_to(self.target_law(), now_s, force_now_n, self.loader.fade_in_s)
        elif msg.request is ControlRequest.DISENGAGE:
            self.engaged = False
            self.last_command_s = None
            self.drive = Drive()
        elif msg.request is ControlRequest.NONE and msg.mode is not self.mode:
            self._forget_stale(msg.mode, now_s)
            self.mode = msg.mode
            if self.engaged:
                self.last_command_s = now_s
                self._fade_to(self.target_law(), now_s, force_now_n, self.loader.fade_in_s)

    def _forget_stale(self, mode: CommandMode, now_s: float) -> None:
        """Drop a stored command of ``mode`` older than the watchdog timeout."""
        timeout = self.loader.watchdog_timeout_s
        if mode is CommandMode.LEGACY and now_s - self.force_cmd_s > timeout:
            self.force_cmd_n = None
        if mode is CommandMode.GRADIENT and now_s - self.gradient_cmd_s > timeout:
            self.gradient_cmd = None

    def foreign_sender(self, now_s: float, force_now_n: float, where: str) -> None:
        """A frame arrived on this loader's own state id: somebody else speaks for it."""
        if not self.latched:
            self._latch(now_s, force_now_n, f"second sender on {where}", fault=True)

    def frame_error(self, now_s: float, force_now_n: float) -> None:
        """An E2E check failed on a frame addressed to this axis."""
        self.e2e_failures += 1
        if (self.engaged and not self.latched
                and self.e2e_failures >= self.loader.e2e_failure_limit):
            self._latch(now_s, force_now_n, f"{self.e2e_failures} consecutive E2E failures",
                        fault=True)

    def frame_ok(self) -> None:
        """A frame addressed to this axis passed its E2E checks."""
        self.e2e_failures = 0

    def watchdog_expired(self, now_s: float) -> bool:
        """True if the command watchdog runs out at ``now_s`` (engaged, no fresh command)."""
        return (self.engaged and not self.latched and self.last_command_s is not None
                and now_s - self.last_command_s >= self.loader.watchdog_timeout_s - 1e-12)

    def tick(self, now_s: float, force_now_n: float) -> None:
        """Watchdog check at a loader sample: latch the safe state if it ran out."""
        if self.watchdog_expired(now_s) and self.last_command_s is not None:
            self._latch(now_s, force_now_n,
                        f"no command for {now_s - self.last_command_s:.3f} s", fault=False)
