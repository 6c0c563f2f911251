"""The test and benchmark harness, apart from the runtime it drives.

- :mod:`loader_rt.testing.faults`: the safety fault campaign (inject a fault into a
  closed loop of the feel computer and the virtual loader, observe, judge), used by
  ``tests/test_fault_campaign.py`` and ``tools/fault_campaign.py``;
- :mod:`loader_rt.testing.bench`: the timing benchmarks behind ``loader-rt bench``;
- :mod:`loader_rt.testing.processes` (a python-can-remote server, stopping a process)
  and :mod:`loader_rt.testing.recorder` (a threaded bus recorder): the cross-process
  tests and ``tools/fault_campaign.py`` / ``tools/drive_campaign.py``.

Nothing in ``loader_rt.runtime`` imports from here.
"""
