"""CiA 402 servo drives over CANopen: the drive profile's objects and state machine
(:mod:`.objects`), the units and factors of one axis (:mod:`.units`), the profile's
``[cia402]`` section (:mod:`.config`) and the message set for the rate plan and the bus
budget (:mod:`.contract`). Pure: the CANopen stack is the ``canopen`` package, imported
only by :mod:`loader_rt.canopen_net`; the link is :mod:`loader_rt.runtime.cia402_link`,
the emulated drive lives in the plant (:mod:`loader_rt.plant.cia402_node`)."""
