"""The codec split: one immutable Contract shared by every node, the E2E channel state
per node (Codec), named compiled fields, and the one rule for what is due when."""

from __future__ import annotations

import pytest

from loader_rt.codec import (
    Codec,
    Contract,
    FieldDecoder,
    FieldEncoder,
    frame_bits,
)
from loader_rt.config import frames_every
from loader_rt.errors import CodecError
from loader_rt.messages import Axis, CommandMode, FeelConfig, ForceCommand, LoaderState
from loader_rt.monitor.busload import classic_frame_bits, wire_bits


def test_codecs_share_one_contract_but_not_their_e2e_state() -> None:
    contract = Contract()
    a, b = Codec(contract=contract), Codec(contract=contract)
    assert a.contract is b.contract
    arb_id, first = a.encode(ForceCommand(Axis.PITCH, 1.0))
    _, second = a.encode(ForceCommand(Axis.PITCH, 1.0))
    assert first[1] & 0x0F == 0 and second[1] & 0x0F == 1  # a's transmit counter moved
    _, other = b.encode(ForceCommand(Axis.PITCH, 1.0))
    assert other == first  # b's did not
    assert a.receive(arb_id, first).kind is None
    assert b.rejected == a.rejected == dict.fromkeys(a.rejected, 0)
    a.receive(arb_id, first)  # the same frame again: a repeat for a, nothing for b
    assert a.rejected["repeated"] == 1 and b.rejected["repeated"] == 0
    with pytest.raises(CodecError, match="not both"):
        Codec("x.dbc", contract=contract)


def test_compiled_fields_are_named() -> None:
    frame = Contract()._by_key[(LoaderState, Axis.PITCH)]
    position = frame.decoder[0]
    assert isinstance(position, FieldDecoder) and isinstance(frame.encoder[0], FieldEncoder)
    assert frame.encoder[0].field == "position_m"
    # the DBC: Position : 16|16@1- (1E-005,0) [-0.32|0.32]
    assert (position.shift, position.mask, position.sign_bit) == (16, 0xFFFF, 0x8000)
    assert (position.raw_lo, position.raw_hi) == (-32000, 32000)
    assert position.scale == pytest.approx(1e-5) and position.table is None


@pytest.mark.parametrize(("cycle_s", "period_s", "expected"), [
    (0.001, 0.001, 1), (0.001, 1 / 32, 1), (0.010, 0.001, 10), (0.020, 1 / 32, 1),
    (0.010, 1 / 64, 1), (0.020, 0.0065, 3), (1.0, 1 / 32, 32), (1.0, 0.001, 1000)])
def test_frames_every(cycle_s: float, period_s: float, expected: int) -> None:
    assert frames_every(cycle_s, period_s) == expected


def test_frames_every_refuses_a_bad_period() -> None:
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="frame period"):
            frames_every(0.01, bad)


def test_expected_period_follows_the_announcement() -> None:
    contract = Contract()
    declared = FeelConfig(1 / 32, CommandMode.LEGACY, True, False, False, 1 / 32)
    force = contract.frame_id(ForceCommand, Axis.PITCH)
    state = contract.frame_id(LoaderState, Axis.PITCH)
    centre = 0x130  # GradientCentre_Pitch, DBC 10 ms
    control = 0x300  # Control_Pitch, DBC 20 ms
    assert contract.expected_period_s(force, None) == pytest.approx(0.001)
    assert contract.expected_period_s(force, declared) == pytest.approx(1 / 32)
    assert contract.expected_period_s(centre, declared) == pytest.approx(1 / 32)
    assert contract.expected_period_s(control, declared) == pytest.approx(1 / 32)
    assert contract.expected_period_s(state, declared) == pytest.approx(1 / 32)
    fast = FeelConfig(0.001, CommandMode.GRADIENT, True, True, True, 0.001)
    assert contract.expected_period_s(centre, fast) == pytest.approx(0.010)
    assert contract.expected_period_s(control, fast) == pytest.approx(0.020)
    assert contract.expected_period_s(state, fast) == pytest.approx(0.001)
    assert all(contract.follows_declaration(m.frame_id) for m in contract.messages())


@pytest.mark.parametrize("dlc", range(9))
def test_one_frame_bits_formula(dlc: int) -> None:
    """The monitor's bit counting starts from the codec's formula (one truth)."""
    bits = classic_frame_bits(0x155, bytes(range(dlc)))
    assert bits.unstuffed == frame_bits(dlc)
    assert bits.worst == frame_bits(dlc, worst_case=True)


def test_remote_frame_bits_use_the_dlc_field() -> None:
    # a remote frame carries no data field: 47 bits unstuffed, whatever its DLC
    for dlc in (0, 4, 8):
        assert wire_bits(0x100, b"", remote=True, dlc=dlc).unstuffed == 47
    # but the DLC field is sent, so its bits enter the real stuffing: after id 0x000
    # a DLC of 0 extends the run of dominant bits, a DLC of 8 (0b1000) breaks it
    stuffed = {dlc: wire_bits(0x000, b"", remote=True, dlc=dlc).actual for dlc in (0, 8)}
    assert stuffed[0] != stuffed[8]
