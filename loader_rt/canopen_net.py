"""The CANopen stack: the ``canopen`` package (SDO, PDO, NMT, SYNC, EMCY, heartbeat),
imported here and nowhere else, fitted to the project's clocks.

canopen normally reads its bus in a ``can.Notifier`` thread, sends its periodic
messages (SYNC, a heartbeat producer) from python-can's cyclic-send threads, and its
SDO client waits on a queue that thread fills. A frame loop on a simulated clock needs
none of that, so:

* :class:`WireNetwork` is a ``canopen.Network`` with no notifier and no bus of its own:
  its owner reads the bus (bounded, ``recv(timeout=0)``) and hands every frame to
  :meth:`~canopen.Network.notify`; every frame canopen sends goes to the owner's
  ``send`` callable (the link's outbox, flushed at the frame instant; the emulated
  drive's stamped send); a periodic message canopen asks for (the NMT slave's
  heartbeat, 0x1017) is a :class:`PeriodicTask` its owner sends at its own times;
* :class:`PumpedNode` is a ``canopen.RemoteNode`` whose SDO client, while it waits
  for the server's answer, *pumps* the owner's bus (``pump(seconds_left)``): reads it
  into ``notify``, and in the simulated world first lets the in-process drive answer.
  The SDO protocol itself (expedited and segmented transfers, aborts, the timeout) is
  upstream's.

:func:`object_dictionary` loads the drive's EDS, shipped in the package data
(``loader_rt/data/cia402_drive.eds``).
"""

from __future__ import annotations

import io
import logging
import time
from collections.abc import Callable
from importlib import resources
from typing import Any

import canopen
from canopen.emcy import EmcyError
from canopen.objectdictionary import ObjectDictionary
from canopen.objectdictionary.eds import import_eds
from canopen.sdo.client import SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

_import_eds: Any = import_eds  # (canopen's parser is untyped)

# canopen logs an SDO timeout or abort at ERROR before it raises; the link turns the
# exception into its one-line refusal, so without an application's own logging set-up
# those records must not reach Python's last-resort handler (a second stderr line)
logging.getLogger("canopen").addHandler(logging.NullHandler())

EDS_NAME = "cia402_drive.eds"

Send = Callable[[int, bytes], None]
"""``(can_id, data)``: put one frame on the owner's bus."""
Pump = Callable[[float], None]
"""``(seconds_left)``: read the owner's bus into the network (waiting at most that long)."""


def eds_text() -> str:
    """The drive's EDS as shipped (package data)."""
    return resources.files("loader_rt").joinpath("data", EDS_NAME).read_text("utf-8")


def object_dictionary(node_id: int) -> ObjectDictionary:
    """The drive's object dictionary for ``node_id`` (``$NODEID`` resolved)."""
    od: ObjectDictionary = _import_eds(io.StringIO(eds_text()), node_id)
    return od


class PeriodicTask:
    """A message canopen asked to send every ``period_s``; sent by the network's owner
    (:meth:`WireNetwork.due`) on its own clock, never by a thread."""

    def __init__(self, can_id: int, data: bytes, period_s: float) -> None:
        self.can_id, self.data, self.period_s = can_id, data, period_s
        self.next_s: float | None = None
        self.stopped = False

    def stop(self) -> None:
        self.stopped = True

    def update(self, data: Any) -> None:
        self.data = bytes(data)


class WireNetwork(canopen.Network):
    """A canopen network its owner drives (module docstring)."""

    def __init__(self, send: Send) -> None:
        super().__init__(None)
        self._send = send
        self.tasks: list[PeriodicTask] = []

    def connect(self, *args: Any, **kwargs: Any) -> WireNetwork:
        raise RuntimeError("a WireNetwork is fed by its owner, it never connects a bus")

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        self._send(can_id, bytes(data))

    def send_periodic(self, can_id: int, data: Any, period: float,
                      remote: bool = False) -> Any:  # (a PeriodicTask, no thread)
        self.tasks = [t for t in self.tasks if not t.stopped]
        task = PeriodicTask(can_id, bytes(data), period)
        self.tasks.append(task)
        return task

    def due(self, now_s: float) -> None:
        """Send every periodic message due at ``now_s`` (the first at once), on a grid of
        absolute deadlines from its first send."""
        for task in self.tasks:
            if task.stopped:
                continue
            if task.next_s is None:
                task.next_s = now_s
            if now_s + 1e-9 >= task.next_s:
                self._send(task.can_id, task.data)
                while task.next_s <= now_s + 1e-9:
                    task.next_s += task.period_s


class _PumpedSdoClient(SdoClient):
    """Upstream's SDO client; its wait reads the owner's bus instead of a notifier's."""

    def __init__(self, rx_cobid: int, tx_cobid: int, od: ObjectDictionary, pump: Pump) -> None:
        super().__init__(rx_cobid, tx_cobid, od)  # type: ignore[no-untyped-call]
        self._pump = pump

    def read_response(self) -> bytes:
        deadline = time.monotonic() + self.RESPONSE_TIMEOUT
        while self.responses.empty() and (left := deadline - time.monotonic()) > 0:
            self._pump(left)
        if self.responses.empty():
            raise SdoCommunicationError("No SDO response received")
        got = super().read_response()  # type: ignore[no-untyped-call]
        return bytes(got)  # upstream's: the answer, or its abort


class PumpedNode(canopen.RemoteNode):
    """A remote node whose SDO client pumps the owner's bus while it waits."""

    def __init__(self, node_id: int, od: ObjectDictionary, pump: Pump) -> None:
        self._pump = pump  # (add_sdo runs inside RemoteNode.__init__)
        super().__init__(node_id, od)

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> SdoClient:
        client = _PumpedSdoClient(rx_cobid, tx_cobid, self.object_dictionary, self._pump)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


LocalNode = canopen.LocalNode
BaseNode402 = canopen.BaseNode402

__all__ = ["EDS_NAME", "BaseNode402", "EmcyError", "LocalNode", "PeriodicTask", "PumpedNode",
           "SdoAbortedError", "SdoCommunicationError", "WireNetwork", "eds_text",
           "object_dictionary"]
