"""loader-rt: a real-time control-loader service for flight simulators.

The package follows one import direction (see ``tests/test_architecture.py``)::

    errors, config, messages
      -> analysis, feel, plant.dynamics        (pure: numpy only)
      -> codec (cantools), bus (python-can)
      -> plant.node, runtime, monitor
      -> cli
"""

__version__ = "0.1.0"
