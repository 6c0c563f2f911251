"""mjbots moteus over CAN FD: the register protocol (:mod:`.protocol`), the gradient law
as position-mode scales (:mod:`.law`), the profile's ``[moteus]`` section
(:mod:`.config`) and the message set for the rate plan and the bus budget
(:mod:`.contract`). Pure: the link is :mod:`loader_rt.runtime.moteus_link`, the
emulated controller lives in the plant."""
