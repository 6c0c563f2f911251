"""The start-up bus-budget check: what the configuration puts on its bus.

Computed from the DBC's frame lengths and the configured rates
(:meth:`loader_rt.rates.RatePlan.budget`): ``LoaderState`` at
``loader.state_period_s``, ``GradientCmd`` at its worst on-change rate
(``gradient_min_period_s``), every other message at its decimated DBC cycle time.
A configuration whose worst-case (fully stuffed) load exceeds ``bus.load_limit``
is refused before anything is opened, with one line naming the load and the
largest contributors.
"""

from __future__ import annotations

from loader_rt.codec import Contract
from loader_rt.config import Profile
from loader_rt.errors import ConfigError
from loader_rt.rates import BusBudget, RatePlan, WireContract


def check_budget(profile: Profile, *, contract: WireContract | None = None,
                 switch_mode: bool = False, plan: RatePlan | None = None) -> BusBudget:
    """The configured bus budget of ``profile``; ``ConfigError`` above ``bus.load_limit``.

    Parameters
    ----------
    profile
        The validated configuration.
    contract
        The wire contract (default: the packaged DBC; an ODrive profile's drives,
        ``loader_rt.runtime.links.wire_contract``).
    switch_mode
        The run will switch to legacy force commands (``--switch-mode-at``): refused
        when the loader reports less often than once a frame.
    plan
        The profile's rate plan on ``contract``, if made already.
    """
    contract = contract or Contract()
    plan = plan or RatePlan.from_profile(profile, contract)
    budget = plan.budget(contract)
    limit = profile.bus.load_limit
    rate = budget.bitrate_bit_per_s
    if budget.worst > limit + 1e-12:
        raise ConfigError(
            f"configured bus load {100 * budget.worst:.1f} % worst case "
            f"({100 * budget.typical:.1f} % typical) on {rate / 1e6:g} Mbit/s exceeds "
            f"bus.load_limit {100 * limit:g} %; largest: {budget.describe()}")
    if switch_mode and plan.state_frames > 1:
        raise ConfigError("--switch-mode-at to legacy force commands needs a loader state every "
                          "frame: configure loader.state_period_s = 0 (one per frame)")
    return budget


__all__ = ["check_budget"]
