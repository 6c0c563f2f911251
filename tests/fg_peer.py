"""A JSBSim process standing in for FlightGear on the network: the UDP test peer.

    python tests/fg_peer.py AIRCRAFT ALT_FT CAS_KTS FDM_PORT CTRLS_PORT DT_S DURATION_S
                            PROTOCOL.xml [DUMP.json]

JSBSim (pip ``jsbsim``) flies the aircraft in real time and streams its state
with its own ``FLIGHTGEAR`` output directive (JSBSim's FGOutputFG writes the
FGNetFDM v24 packet) to 127.0.0.1:FDM_PORT. Controls arrive on
127.0.0.1:CTRLS_PORT in FlightGear's generic protocol and are applied as
FlightGear applies them (tests/fg_reference.GenericInput reads PROTOCOL.xml,
the file loader-rt ships for $FG_ROOT/Protocol/) to a FlightGear-like property
tree, from which the flight controls go into JSBSim the way FlightGear's JSBSim
interface passes them (``/controls/flight/elevator`` -> ``fcs/elevator-cmd-norm``,
``aileron``, ``rudder``, ``elevator-trim`` -> ``fcs/pitch-trim-cmd-norm``). As in
FlightGear, the trim JSBSim finds at start is written back to
``/controls/flight/elevator-trim``: the pilot's trim stays unless a packet
writes it. On SIGTERM the property tree is written to DUMP.json (if given).
Nothing here imports loader_rt. Loopback only.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import tempfile
import time

import jsbsim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fg_reference import GenericInput, flightgear_properties
from jsbsim_quiet import Quiet

TO_JSBSIM = {
    "/controls/flight/elevator": "fcs/elevator-cmd-norm",
    "/controls/flight/aileron": "fcs/aileron-cmd-norm",
    "/controls/flight/rudder": "fcs/rudder-cmd-norm",
    "/controls/flight/elevator-trim": "fcs/pitch-trim-cmd-norm",
}


def main() -> None:
    aircraft, alt_ft, kts, fdm_port, ctrls_port, dt_s, duration_s, protocol = sys.argv[1:9]
    dump = sys.argv[9] if len(sys.argv) > 9 else None
    dt = float(dt_s)
    generic = GenericInput(protocol)
    props = flightgear_properties()
    applied = {"records": 0, "wrong_length": 0}

    def drain() -> None:
        while True:
            try:
                data = rx.recv(2048)
            except BlockingIOError:
                return
            if generic.apply(data, props):
                applied["records"] += 1
            else:
                applied["wrong_length"] += 1

    def stop() -> None:
        drain()  # what arrived before the end is part of the record
        if dump:
            with open(dump + ".tmp", "w") as f:
                json.dump({"props": props, **applied}, f)
            os.replace(dump + ".tmp", dump)
        os._exit(0)

    # the handler only asks: the loop ends between two drains (a handler that wrote the
    # record itself could run between a recv and its handling and lose that datagram)
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stopping.append(signum))
    jsbsim.set_logger(Quiet())
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", int(ctrls_port)))
    rx.setblocking(False)
    with tempfile.TemporaryDirectory() as tmp:
        directive = os.path.join(tmp, "fg_out.xml")
        with open(directive, "w") as f:
            f.write(f'<?xml version="1.0"?>\n<output name="127.0.0.1" type="FLIGHTGEAR" '
                    f'port="{int(fdm_port)}" protocol="UDP" rate="{round(1 / dt)}"/>\n')
        fdm = jsbsim.FGFDMExec(None)
        fdm.load_model(aircraft)
        fdm.set_output_directive(directive)
        fdm["ic/h-sl-ft"] = float(alt_ft)
        fdm["ic/vc-kts"] = float(kts)
        fdm["ic/gamma-deg"] = 0.0
        fdm.set_dt(dt)
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["gear/gear-cmd-norm"] = 0.0
        fdm.do_trim(1)
        props["/controls/flight/elevator-trim"] = fdm["fcs/pitch-trim-cmd-norm"]
        t0 = time.monotonic()
        k = 0
        while k * dt < float(duration_s) and not stopping:
            drain()
            for prop, node in TO_JSBSIM.items():
                fdm[node] = props[prop]
            fdm.run()
            k += 1
            delay = t0 + k * dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    stop()


if __name__ == "__main__":
    main()
