"""The supervisor's refresh shortcut (a repeated gradient command keeps the drive)
against the rule it stands for: ``_same_law(target_law(), drive.target)``."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from loader_rt.config import load_profile
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    ForceCommand,
    GradientCommand,
)
from loader_rt.plant.dynamics import Drive
from loader_rt.plant.supervisor import AxisSupervisor, _same_law

P = Axis.PITCH
PROFILE = load_profile("three-axis-1khz")
# few values, signed zeros among them: repeats and -0.0 / 0.0 pairs are common
_V = st.sampled_from([0.0, -0.0, 1.0, 250.0, 0.003, -0.003])
_CMD = st.one_of(
    st.builds(lambda f: ForceCommand(axis=P, force_n=f), _V),
    st.builds(lambda k, b, f: GradientCommand(axis=P, gradient_n_per_m=k, damping_n_s_per_m=b,
                                              offset_force_n=f), _V, _V, _V),
    st.builds(lambda x: CentreCommand(axis=P, centre_m=x), _V),
    st.sampled_from([ControlCommand(axis=P, request=r, mode=m)
                     for r in (ControlRequest.ENGAGE, ControlRequest.NONE, ControlRequest.REARM)
                     for m in (CommandMode.LEGACY, CommandMode.GRADIENT)]),
)


class _Reference(AxisSupervisor):
    def _retarget(self) -> None:  # the rule, literally
        d = self.drive
        target = self.target_law()
        if not _same_law(target, d.target):
            self.drive = Drive(target, d.start, d.fade_start_s, d.fade_s)


def _fingerprint(sup: AxisSupervisor) -> tuple[Any, ...]:
    return (repr(sup.drive), sup.engaged, sup.latched, sup.mode, sup.implausible,
            sup.ignored, repr(sup.gradient_cmd), repr(sup.force_cmd_n), repr(sup.centre_m))


@settings(max_examples=300, deadline=None)
@given(st.lists(_CMD, min_size=1, max_size=40))
def test_refresh_shortcut_keeps_the_rule(commands: list[Any]) -> None:
    cfg = PROFILE.axis(P)
    lean = AxisSupervisor(PROFILE.loader, CommandMode.GRADIENT, axis=cfg)
    ref = _Reference(PROFILE.loader, CommandMode.GRADIENT, axis=cfg)
    for i, msg in enumerate(commands):
        t = 0.001 * i
        was_lean, was_ref = lean.drive, ref.drive
        lean.command(msg, t, 0.0, 0.0, 0.0)
        ref.command(msg, t, 0.0, 0.0, 0.0)
        assert _fingerprint(lean) == _fingerprint(ref)
        # the same decision: the drive object kept, or a new one
        assert (lean.drive is was_lean) == (ref.drive is was_ref)


def test_a_repeated_gradient_command_keeps_the_drive_and_a_signed_zero_does_not() -> None:
    sup = AxisSupervisor(PROFILE.loader, CommandMode.GRADIENT, axis=PROFILE.axis(P))
    sup.command(ControlCommand(axis=P, request=ControlRequest.ENGAGE, mode=CommandMode.GRADIENT),
                0.0, 0.0)
    cmd = GradientCommand(axis=P, gradient_n_per_m=800.0, damping_n_s_per_m=0.0,
                          offset_force_n=0.0)
    sup.command(cmd, 0.001, 0.0)
    drive = sup.drive
    assert drive.target.gradient_n_per_m == 800.0
    sup.command(cmd, 0.002, 0.0)
    assert sup.drive is drive  # a refresh
    sup.command(GradientCommand(axis=P, gradient_n_per_m=800.0, damping_n_s_per_m=-0.0,
                                offset_force_n=0.0), 0.003, 0.0)
    assert sup.drive is not drive  # -0.0 is another float (as _same_law says)
