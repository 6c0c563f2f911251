"""The FlightGear generic-protocol files we ship (loader_rt/flight/protocol/) and the
records we pack for them, read by tests/fg_reference.GenericInput (FlightGear's
rules from generic.cxx): every set of controls shipped and equal to what the code
generates, the record length FlightGear expects, FlightGear's clipping, a record of
another length not applied, and trim only in the -trim files."""

from __future__ import annotations

import itertools

import pytest
from fg_reference import GenericInput, flightgear_properties
from hypothesis import given
from hypothesis import strategies as st

from loader_rt.flight.config import CONTROLS
from loader_rt.flight.generic import (
    GenericControls,
    every_protocol,
    protocol_name,
    shipped_dir,
    shipped_file,
)

SETS = [(c, t) for n in range(1, 4) for c in itertools.combinations(CONTROLS, n)
        for t in (False, True) if not t or "elevator" in c]


def test_every_set_is_shipped_as_generated() -> None:
    shipped = {p.stem: p.read_text() for p in shipped_dir().glob("*.xml")}
    assert shipped == every_protocol()
    assert len(shipped) == len(SETS) == 11


@pytest.mark.parametrize(("controls", "trim"), SETS, ids=lambda v: str(v))
def test_flightgear_reads_the_file_as_we_pack_it(controls: tuple[str, ...], trim: bool) -> None:
    fg = GenericInput(str(shipped_file(controls, trim)))
    ours = GenericControls(controls, trim)
    assert fg.record_length == ours.size == 8 * (len(controls) + trim)
    nodes = [c["node"] for c in fg.chunks]
    assert nodes == [f"/controls/flight/{c}" for c in controls] + (
        ["/controls/flight/elevator-trim"] if trim else [])
    props = flightgear_properties()
    before = dict(props)
    values = {c: 0.25 * (i + 1) for i, c in enumerate(controls)}
    values["elevator_trim"] = -0.1
    assert fg.apply(ours.build(values), props)
    for c in controls:
        assert props[f"/controls/flight/{c}"] == values[c]
    assert (props["/controls/flight/elevator-trim"] == -0.1) is trim
    assert {k for k in props if props[k] != before[k]} <= set(nodes)
    assert not fg.apply(ours.build(values) + b"\0", props)  # another length: not applied
    assert protocol_name(controls, trim) == shipped_file(controls, trim).stem


@given(st.floats(-10, 10), st.floats(-10, 10))
def test_flightgear_clips_to_the_files_limits(elevator: float, rudder: float) -> None:
    fg = GenericInput(str(shipped_file(("elevator", "rudder"), False)))
    props = flightgear_properties()
    fg.apply(GenericControls(("elevator", "rudder"), False).build(
        {"elevator": elevator, "rudder": rudder}), props)
    assert props["/controls/flight/elevator"] == max(-1.0, min(1.0, elevator))
    assert props["/controls/flight/rudder"] == max(-1.0, min(1.0, rudder))


def test_bad_sets_are_refused() -> None:
    with pytest.raises(ValueError):
        GenericControls((), False)
    with pytest.raises(ValueError):
        GenericControls(("flaps",), False)
    with pytest.raises(ValueError, match="elevator trim needs the elevator"):
        GenericControls(("aileron",), True)
