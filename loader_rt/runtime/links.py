"""The loader link of a profile: the project's DBC, an ODrive, a moteus or CiA 402 drives
(``loader.protocol``).

:func:`wire_contract` is what the start-up budget and the rate plan read;
:func:`open_link` is the link the frame loop talks to (None: the loop's default, the
project's DBC on its codec, :class:`~loader_rt.runtime.dbc_link.DbcLink`). Both
validate the profile's ``[odrive]`` / ``[moteus]`` / ``[cia402]`` section first (one-line
``ConfigError``).
"""

from __future__ import annotations

from collections.abc import Callable

from loader_rt.bus import Bus
from loader_rt.cia402.config import cia402_config
from loader_rt.cia402.contract import Cia402Contract
from loader_rt.codec import Contract
from loader_rt.config import Profile
from loader_rt.moteus.config import moteus_config
from loader_rt.moteus.contract import MoteusContract
from loader_rt.odrive.config import odrive_config
from loader_rt.odrive.contract import OdriveContract
from loader_rt.rates import RatePlan, WireContract
from loader_rt.runtime.cia402_link import Cia402Link, Peer
from loader_rt.runtime.dbc_link import FrameSink
from loader_rt.runtime.link import LoaderLink
from loader_rt.runtime.moteus_link import MoteusLink
from loader_rt.runtime.odrive_link import OdriveLink


def wire_contract(profile: Profile) -> WireContract:
    """The message set ``profile`` puts on its bus (the DBC, or its drives')."""
    if profile.loader.protocol == "odrive":
        return OdriveContract(odrive_config(profile), profile.period_s)
    if profile.loader.protocol == "moteus":
        return MoteusContract(moteus_config(profile), profile.period_s)
    if profile.loader.protocol == "cia402":
        return Cia402Contract(cia402_config(profile), profile.period_s)
    return Contract()


def open_link(profile: Profile, bus: Bus, *, now: Callable[[], float],
              wall_clock: Callable[[], float] | None = None,
              sink: FrameSink | None = None, peer: Peer | None = None) -> LoaderLink | None:
    """The link ``profile``'s loader speaks on ``bus``; None for the project's DBC.
    ``peer``: the in-process loader's answer hook (CiA 402's start-up SDO, the
    simulated world)."""
    if profile.loader.protocol == "moteus":
        mc = moteus_config(profile)
        mplan = RatePlan.from_profile(profile, MoteusContract(mc, profile.period_s))
        return MoteusLink(bus, mc, mplan, profile, now=now, wall_clock=wall_clock, sink=sink)
    if profile.loader.protocol == "cia402":
        c402 = cia402_config(profile)
        plan402 = RatePlan.from_profile(profile, Cia402Contract(c402, profile.period_s))
        link = Cia402Link(bus, c402, plan402, profile, now=now, wall_clock=wall_clock,
                          sink=sink, peer=peer)
        link.start()  # the drives configured over SDO before the first frame (or refused)
        return link
    if profile.loader.protocol != "odrive":
        return None
    config = odrive_config(profile)
    plan = RatePlan.from_profile(profile, OdriveContract(config, profile.period_s))
    return OdriveLink(bus, config, plan, profile, now=now, wall_clock=wall_clock, sink=sink)


__all__ = ["open_link", "wire_contract"]
