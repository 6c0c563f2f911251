"""The lean path of one loader sample (:meth:`VirtualLoader.sample` with ``lean=True``).

:func:`sample_lean` is bit for bit the general sample of
:mod:`loader_rt.plant.node` (``VirtualLoader._sample_general``, what ``lean=False``
runs and ``tests/test_plant_batch.py`` compares with): the same steps in the same
order with the same floats. It differs only in how it gets there: the held-law
closed form of :meth:`AxisPlant.advance`, the watchdog test and the lean branch of
:meth:`AxisPlant.force_now` run inline for every axis whose cached drive, pilot
span and map hold (else the methods are called, which decide as before), and the
per-sample constants are read once. A sample of a loader at the frame rate (every
sample at a frame deadline, with frames to receive) goes through here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from loader_rt.plant.dynamics import MAPS_GENERATION

if TYPE_CHECKING:
    from loader_rt.plant.node import VirtualLoader

__all__ = ["sample_lean"]


def sample_lean(ld: VirtualLoader, now_s: float,
                before_send: Callable[[float], None] | None) -> None:
    """One loader sample at ``now_s`` (see :meth:`VirtualLoader.sample`), lean."""
    origin = ld._origin_s
    if origin is None:
        origin = ld._origin_s = now_s
    t_rel = now_s - origin
    h = ld.inner_step_s
    t_prev = ld._inner_index * h
    axes = ld._axis_list
    # 1. receive (frames are taken as arrived at this sample)
    ready = ld._rx_ready
    if ready is None or ready():
        recv, receive = ld.bus.recv, ld._receive
        while (frame := recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_remote_frame:
                ld.rx_errors["error_frame" if frame.is_error_frame else "remote_frame"] += 1
                continue
            receive(frame.arbitration_id, bytes(frame.data), extended=frame.is_extended_id)
    # 2. integrate with the laws that held since the previous sample
    if ld._started:
        steps = round((t_rel - t_prev) / h)
        if steps > 0:
            ld._inner_index += steps
            t_now = ld._inner_index * h
            span = t_now - t_prev
            for a in axes:
                # AxisPlant.advance's closed form when its cached drive, pilot span and
                # map of this span hold (every test it makes, in its order); else the call
                if (a.sup.drive is a.d_drive and a.lean_advance and a.d_coeffs and not a.stuck
                        and t_prev >= a.d_settled_s and a.pilot is a.p_pilot
                        and a.p_from <= t_prev and t_now < a.p_to
                        and MAPS_GENERATION[0] == a.m_gen):
                    mp = a.m_maps.get(span)
                    if mp is not None:
                        a.m_span, a.m_map = span, mp
                        if a.held_fits(mp):
                            a.held_step(mp, t_now)
                            continue
                a.advance(t_prev, t_now)
    else:
        ld._started = True
        ld._inner_index = round(t_rel / h)
    t_now = ld._inner_index * h
    # 3. E2E results in arrival order; commands due now act from now on
    pending = ld._pending
    if ld._inbox:
        ld._apply_inbox(t_rel, t_now)
    if pending and pending[0][0] <= t_rel + 1e-9:
        by_axis = ld._axes
        while pending and pending[0][0] <= t_rel + 1e-9:
            _, axis, msg = pending.popleft()
            a = by_axis[axis]
            a.sup.command(msg, t_now, a.law_now(t_now), a.x, a.v)
    # 4. watchdog, report (every state_every-th sample since the origin)
    slot = round(t_rel / ld.period_s) // ld.state_every
    report = slot != ld._state_slot
    ld._state_slot = slot
    observer = ld.observer
    if report and before_send is not None:
        before_send(now_s)
    for a in axes:
        sup = a.sup
        # AxisSupervisor.watchdog_expired, inline
        if (sup.engaged and not sup.latched and sup.last_command_s is not None
                and t_now - sup.last_command_s >= sup.loader.watchdog_timeout_s - 1e-12):
            sup.tick(t_now, a.law_now(t_now), a.x, a.v)
        # AxisPlant.force_now: law_now's lean branch inline when it applies
        if (sup.drive is a.d_drive and a.lean_law and a.d_coeffs and not a.stuck
                and t_now >= a.d_settled_s):
            f_law = a.k * a.x + a.c * a.v + a.f
            lim = a.lim
            f_law = lim if f_law > lim else -lim if f_law < -lim else f_law
        else:
            f_law = a.law_now(t_now)
        x, travel = a.x, a.travel
        if x > travel:
            force = f_law + a.kstop * (x - travel)
        elif x < -travel:
            force = f_law + a.kstop * (x + travel)
        else:
            force = f_law + 0.0
        a.force_n = force
        if observer is not None:
            observer(a.axis, now_s, x, force)
        if report:
            ld._send(a, now_s)
    ld.samples += 1
    ld.last_sample_s = now_s
