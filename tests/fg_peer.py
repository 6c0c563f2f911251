"""A JSBSim process speaking FlightGear's native protocols: the UDP test peer.

    python tests/fg_peer.py AIRCRAFT ALT_FT CAS_KTS FDM_PORT CTRLS_PORT DT_S DURATION_S

JSBSim (pip ``jsbsim``) flies the aircraft in real time and streams its state
with its own ``FLIGHTGEAR`` output directive (JSBSim's FGOutputFG writes the
FGNetFDM v24 packet) to 127.0.0.1:FDM_PORT. It reads FGNetCtrls v27 packets
on 127.0.0.1:CTRLS_PORT, decoded with the ctypes transcription of
net_ctrls.hxx (tests/fg_reference.py, not loader-rt's construct table), and
applies elevator, aileron, rudder and elevator trim as FlightGear would.
Nothing here imports loader_rt. Loopback only.
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
import time

import jsbsim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fg_reference import FGNetCtrls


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


def main() -> None:
    aircraft, alt_ft, kts, fdm_port, ctrls_port, dt_s, duration_s = sys.argv[1:8]
    dt = float(dt_s)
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
        size = len(bytes(FGNetCtrls()))
        t0 = time.monotonic()
        k = 0
        while k * dt < float(duration_s):
            latest = None
            while True:
                try:
                    data = rx.recv(2048)
                except BlockingIOError:
                    break
                if len(data) == size:
                    latest = data
            if latest is not None:
                c = FGNetCtrls.from_buffer_copy(latest)
                if c.version == 27:
                    fdm["fcs/elevator-cmd-norm"] = c.elevator
                    fdm["fcs/aileron-cmd-norm"] = c.aileron
                    fdm["fcs/rudder-cmd-norm"] = c.rudder
                    fdm["fcs/pitch-trim-cmd-norm"] = c.elevator_trim
            fdm.run()
            k += 1
            delay = t0 + k * dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)


if __name__ == "__main__":
    main()
