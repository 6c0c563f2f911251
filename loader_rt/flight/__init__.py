"""The simulator link: the flight model that drives the feel (issue 11).

- :mod:`.model`: the boundary (``FlightModel`` protocol, ``Controls``, ``FlightState``)
  and where in the frame it is called;
- :mod:`.config`: ``FlightConfig``, per-axis mapping, ``flight_config_from_dict``;
- :mod:`.jsbsim_model`: JSBSim in-process (the default);
- :mod:`.udp`: the UDP endpoint of an external simulator (the only I/O here), with
  its wire formats :mod:`.flightgear` (FGNetFDM v24/v25 in via :mod:`.fgnet`,
  generic-protocol controls out via :mod:`.generic` and the shipped ``protocol/``
  files) and :mod:`.xplane` (X-Plane 11/12 RREF in, DREF out);
- :mod:`.link`: what every link does with its data (plausibility via
  :mod:`.plausibility`, hold/fade, trim measured, events, counters), pure;
- :mod:`.link_metrics`: the link's Prometheus families (``run --metrics``);
- :mod:`.factory`: ``open_flight_model(config, period_s)``, embedded or link;
- :mod:`.feel_input`: ``flight_feel``, schedule + bob weight + fade for one axis;
- :mod:`.summary`: the run summary's ``aircraft`` block;
- :mod:`.bobweight`, :mod:`.fade`, :mod:`.atmosphere`: pure helpers.

Only :mod:`.udp` imports asyncio/socket (and :mod:`.link_metrics` prometheus-client). This package imports nothing heavy
at import time: import the submodule you need.
"""
