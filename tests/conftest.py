"""Shared test set-up: hypothesis profiles.

``ci`` is derandomized (the same examples on every run, so a CI failure is
reproducible and a pass is not luck) and has no deadline (the CI machine is
shared); ``dev`` keeps hypothesis' random exploration for local runs. The
profile is ``$HYPOTHESIS_PROFILE`` if set, else ``ci`` when ``CI=true`` (as
``.ci/run`` and most CI services set it), else ``dev``.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, database=None,
                          print_blob=True)
settings.register_profile("dev", deadline=None)


def _profile() -> str:
    chosen = os.environ.get("HYPOTHESIS_PROFILE")
    if chosen:
        return chosen
    return "ci" if os.environ.get("CI", "").lower() in ("true", "1") else "dev"


settings.load_profile(_profile())
