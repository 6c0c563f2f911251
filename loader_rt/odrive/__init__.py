"""ODrive CANSimple: the protocol (:mod:`.protocol`), the gradient law in the drive's
own loop (:mod:`.law`), the profile's ``[odrive]`` section (:mod:`.config`) and the
message set for the rate plan and the bus budget (:mod:`.contract`). Pure: the link
is :mod:`loader_rt.runtime.odrive_link`, the emulated drive lives in the plant."""
