"""An emulated X-Plane 11/12 UDP endpoint driven by JSBSim: the X-Plane test peer.

    python tests/xp_peer.py HOST PORT ALT_FT CAS_KTS DT_S DURATION_S LOG.json

Listens on HOST:PORT (127.0.0.1 or ::1) as X-Plane listens on its port 49000,
written from X-Plane's UDP reference ("Exchanging Data with X-Plane"), not from
loader-rt: an ``RREF`` request (``"RREF\\0"``, int32 freq, int32 index,
char[400]) subscribes the sender's address to a dataref at ``freq`` Hz (0 ends
it) and the answers go back as ``"RREF,"`` plus (int32 index, float32 value)
pairs; a ``DREF`` (``"DREF\\0"``, float32 value, char[500]) sets a dataref.
The datarefs come from a JSBSim T-38 flown in real time (trimmed at start):

    sim/flightmodel/forces/g_nrml                -accelerations/n-pilot-z-norm
    sim/flightmodel/position/indicated_airspeed   velocities/vc-kts
    sim/flightmodel/position/true_airspeed        velocities/vt-fps (m/s)
    sim/weather/rho                               atmosphere/rho-slugs_ft3 (kg/m^3)
    sim/flightmodel/position/elevation            position/h-sl-ft (m)
    sim/cockpit2/controls/elevator_trim          -fcs/pitch-trim-cmd-norm (+ nose up)
    sim/flightmodel/failures/onground_any         gear/wow

and, as X-Plane does, the yoke ratio of an axis drives the surface only while
its ``sim/operation/override/override_joystick_<axis>`` is set (otherwise the
hardware's, here centred); a written ``elevator_trim`` sets JSBSim's trim.
On SIGTERM (or at the end) LOG.json gets every datagram received (hex), the
final dataref table and the overrides ever set. Nothing here imports loader_rt.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import sys
import time

import jsbsim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from jsbsim_quiet import Quiet  # the tests' folder, not loader_rt

READ = {
    "sim/flightmodel/forces/g_nrml": lambda f: -f["accelerations/n-pilot-z-norm"],
    "sim/flightmodel/position/indicated_airspeed": lambda f: f["velocities/vc-kts"],
    "sim/flightmodel/position/true_airspeed": lambda f: f["velocities/vt-fps"] * 0.3048,
    "sim/weather/rho": lambda f: f["atmosphere/rho-slugs_ft3"] * 515.378818,
    "sim/flightmodel/position/elevation": lambda f: f["position/h-sl-ft"] * 0.3048,
    "sim/cockpit2/controls/elevator_trim": lambda f: -f["fcs/pitch-trim-cmd-norm"],
    "sim/flightmodel/failures/onground_any": lambda f: f["gear/wow"],
}
AXES = {  # override, yoke ratio, JSBSim command, sign (X-Plane ratio -> JSBSim command)
    "pitch": ("sim/operation/override/override_joystick_pitch",
              "sim/joystick/yoke_pitch_ratio", "fcs/elevator-cmd-norm", -1.0),
    "roll": ("sim/operation/override/override_joystick_roll",
             "sim/joystick/yoke_roll_ratio", "fcs/aileron-cmd-norm", 1.0),
    "heading": ("sim/operation/override/override_joystick_heading",
                "sim/joystick/yoke_heading_ratio", "fcs/rudder-cmd-norm", 1.0),
}


def cstring(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")


class Peer:
    """What the emulated X-Plane received, its datarefs and subscriptions, on one socket."""

    def __init__(self, sock: socket.socket, log_path: str) -> None:
        self.sock, self.log_path = sock, log_path
        self.received: list[str] = []
        self.drefs: dict[str, float] = {}
        self.overridden: set[str] = set()
        self.subs: dict[tuple, dict[int, tuple[str, int]]] = {}  # sender -> index -> (name, freq)
        self.last_sent: dict[tuple, float] = {}

    def handle(self, data: bytes, addr: tuple) -> None:
        self.received.append(data.hex())
        if data[:5] == b"RREF\0" and len(data) == 413:
            freq, index = struct.unpack_from("<ii", data, 5)
            table = self.subs.setdefault(addr, {})
            if freq > 0:
                table[index] = (cstring(data[13:]), freq)
            else:
                table.pop(index, None)
        elif data[:5] == b"DREF\0" and len(data) == 509:
            (value,) = struct.unpack_from("<f", data, 5)
            name = cstring(data[9:])
            self.drefs[name] = value
            if name.startswith("sim/operation/override/") and value:
                self.overridden.add(name)

    def drain(self) -> None:
        while True:
            try:
                self.handle(*self.sock.recvfrom(2048))
            except BlockingIOError:
                return

    def stop(self, signum: object = None, frame: object = None) -> None:
        self.drain()  # what arrived before the signal is part of the record
        with open(self.log_path + ".tmp", "w") as f:
            json.dump({"received": self.received, "drefs": self.drefs,
                       "overridden": sorted(self.overridden)}, f)
        os.replace(self.log_path + ".tmp", self.log_path)
        os._exit(0)

    def apply(self, fdm: jsbsim.FGFDMExec) -> None:
        """The controls the client overrides, into the flight model."""
        drefs = self.drefs
        for override, ratio, node, sign in AXES.values():
            fdm[node] = sign * drefs.get(ratio, 0.0) if drefs.get(override) else 0.0
        if "sim/cockpit2/controls/elevator_trim" in drefs:
            fdm["fcs/pitch-trim-cmd-norm"] = -drefs["sim/cockpit2/controls/elevator_trim"]

    def publish(self, fdm: jsbsim.FGFDMExec, now: float) -> None:
        """An RREF answer to every subscriber that is due."""
        for addr, table in self.subs.items():
            if not table:
                continue
            freq = max(f for _, f in table.values())
            if now - self.last_sent.get(addr, 0.0) < 1.0 / freq:
                continue
            self.last_sent[addr] = now
            pairs = b"".join(struct.pack("<if", i, READ[name](fdm) if name in READ else 0.0)
                             for i, (name, _) in sorted(table.items()))
            self.sock.sendto(b"RREF," + pairs, addr)


def trimmed_t38(alt_ft: float, kts: float, dt: float) -> jsbsim.FGFDMExec:
    jsbsim.set_logger(Quiet())
    fdm = jsbsim.FGFDMExec(None)
    fdm.load_model("T38")
    fdm["ic/h-sl-ft"] = alt_ft
    fdm["ic/vc-kts"] = kts
    fdm["ic/gamma-deg"] = 0.0
    fdm.set_dt(dt)
    fdm.run_ic()
    fdm["propulsion/set-running"] = -1
    fdm["gear/gear-cmd-norm"] = 0.0
    fdm.do_trim(1)
    return fdm


def main() -> None:
    host, port, alt_ft, kts, dt_s, duration_s, log_path = sys.argv[1:8]
    dt = float(dt_s)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.bind((host, int(port)))
    sock.setblocking(False)
    peer = Peer(sock, log_path)
    # the handler only asks: the loop stops between two drains (a handler that drained
    # and wrote the log itself could run between a recvfrom and its handling, and lose
    # that datagram: the client's last ones, its release, arrive just before the signal)
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stopping.append(signum))
    fdm = trimmed_t38(float(alt_ft), float(kts), dt)
    print("ready", flush=True)  # trimmed and listening: the test starts its daemon now
    t0 = time.monotonic()
    k = 0
    while k * dt < float(duration_s) and not stopping:
        peer.drain()
        peer.apply(fdm)
        fdm.run()
        k += 1
        peer.publish(fdm, time.monotonic())
        delay = t0 + k * dt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    peer.stop()


if __name__ == "__main__":
    main()
