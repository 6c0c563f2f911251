"""Prometheus metric families of the flight model and its link (for ``run --metrics``).

Read at scrape time from the live model (``loader_rt.runtime.exporter``'s
``DaemonCollector`` yields them), never on the frame path. Every family is
yielded even without a flight model or link (no series then), so a dashboard
query always names an exported metric:

- ``loader_rt_flight_link_state``: state set ``waiting``/``live``/``held``/``faded``;
- ``loader_rt_flight_link_packets_total``: good packets;
- ``loader_rt_flight_link_rejects_total{kind}``: datagrams not used, by kind
  (wire: ``short``, ``oversize``, ``version``, ``nonfinite``, ``malformed``,
  ``foreign``; plausibility: ``n_z_range``, ``n_z_rate``, ``q_rate`` ...);
- ``loader_rt_flight_link_age_seconds``: age of the newest good packet;
- ``loader_rt_flight_link_fades_total``, ``..._restarts_total``;
- ``loader_rt_flight_link_controls_total{result}``: controls packets ``sent``,
  ``dropped`` (socket backlog), ``failed``;
- ``loader_rt_flight_feel_blend``, ``loader_rt_flight_n_z``,
  ``loader_rt_flight_dynamic_pressure_pascals``: what the feel uses now.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, StateSetMetricFamily

from loader_rt.flight.link import LinkState
from loader_rt.flight.plausibility import REJECTS

if TYPE_CHECKING:
    from prometheus_client.metrics_core import Metric

    from loader_rt.flight.model import FlightModel

WIRE_REJECTS = ("short", "oversize", "version", "nonfinite", "malformed", "foreign")
STATES = tuple(s.value for s in LinkState)


def link_families(name: str, model: FlightModel | None, *, label: str) -> Iterator[Metric]:
    """The families of ``model`` (an embedded model: only the flight gauges), each series
    labelled ``label=name`` (the exporter's ``loader`` label)."""
    from loader_rt.flight.udp import UdpFlightModel  # a link exists only when one is open

    lab = [label]
    row = [name]
    state = StateSetMetricFamily("loader_rt_flight_link_state", "State of the simulator "
                                 "link (one series per state, 1 for the current one).",
                                 labels=lab)
    packets = CounterMetricFamily("loader_rt_flight_link_packets", "Good flight-data "
                                  "packets from the simulator.", labels=lab)
    rejects = CounterMetricFamily("loader_rt_flight_link_rejects", "Simulator datagrams not "
                                  "used, by kind (wire format or plausibility).",
                                  labels=[label, "kind"])
    age = GaugeMetricFamily("loader_rt_flight_link_age", "Age of the newest good packet.",
                            labels=lab, unit="seconds")
    fades = CounterMetricFamily("loader_rt_flight_link_fades", "Fades to the static feel "
                                "(data lost or implausible).", labels=lab)
    restarts = CounterMetricFamily("loader_rt_flight_link_restarts", "Simulator restarts "
                                   "accepted (a new self-consistent stream).", labels=lab)
    controls = CounterMetricFamily("loader_rt_flight_link_controls", "Controls packets to "
                                   "the simulator by result (sent, dropped, failed).",
                                   labels=[label, "result"])
    blend = GaugeMetricFamily("loader_rt_flight_feel_blend", "Share of the flight-driven feel "
                              "applied (1: flight, 0: the static feel).", labels=lab)
    n_z = GaugeMetricFamily("loader_rt_flight_n_z", "Normal load factor the feel uses [g].",
                            labels=lab)
    q = GaugeMetricFamily("loader_rt_flight_dynamic_pressure", "Dynamic pressure the feel "
                          "uses.", labels=lab, unit="pascals")
    if model is not None:
        s = model.state  # immutable, replaced whole by the frame path
        blend.add_metric(row, s.feel_blend)
        n_z.add_metric(row, s.n_z_g)
        q.add_metric(row, s.dynamic_pressure_pa)
    if isinstance(model, UdpFlightModel):
        c = model.counters()  # a fresh dict
        current = model.link_state.value
        state.add_metric(row, {v: v == current for v in STATES})
        packets.add_metric(row, c["packets"])
        for kind in (*WIRE_REJECTS, *(v.value for v in REJECTS)):
            rejects.add_metric([name, kind], c.get(kind, 0))
        a = model.age_s()
        age.add_metric(row, a if a is not None else math.nan)
        fades.add_metric(row, c["fades"])
        restarts.add_metric(row, c["restarts"])
        for result, key in (("sent", "sent"), ("dropped", "send_dropped"),
                            ("failed", "send_errors")):
            controls.add_metric([name, result], c[key])
    yield from (state, packets, rejects, age, fades, restarts, controls, blend, n_z, q)
