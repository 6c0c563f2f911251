"""A JSBSim logger that says nothing, for the test peers (standalone simulator stand-ins
that import nothing of loader_rt)."""

from __future__ import annotations

import jsbsim


class Quiet(jsbsim.FGLogger):
    def set_level(self, level):
        pass

    def file_location(self, filename, line):
        pass

    def message(self, message):
        pass

    def format(self, fmt):
        pass

    def flush(self):
        pass
