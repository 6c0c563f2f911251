"""The simulator link: the flight model that drives the feel (issue 11).

- :mod:`.model`: the boundary (``FlightModel`` protocol, ``Controls``, ``FlightState``)
  and where in the frame it is called;
- :mod:`.config`: ``FlightConfig``, per-axis mapping, ``flight_config_from_dict``;
- :mod:`.jsbsim_model`: JSBSim in-process (the default);
- :mod:`.fgnet` and :mod:`.udp`: FlightGear native FDM/ctrls over UDP;
- :mod:`.factory`: ``open_flight_model(config, period_s)``, embedded or link;
- :mod:`.feel_input`: ``flight_feel``, schedule + bob weight + fade for one axis;
- :mod:`.summary`: the run summary's ``aircraft`` block;
- :mod:`.bobweight`, :mod:`.fade`, :mod:`.atmosphere`: pure helpers.

Only :mod:`.udp` imports asyncio/socket. This package imports nothing heavy
at import time: import the submodule you need.
"""
