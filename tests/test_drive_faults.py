"""``loader-rt plant --drive-fault KIND@SECONDS`` for every emulated drive
(loader_rt.plant.drive_faults): each protocol's kinds parsed or refused in one line, and,
wired into the emulated drive as the plant wires it (its silence and after-sample
hooks), each fault seen by the feel computer through its own link at its time: an
error LATCHED with its name, a lost stream SAFE within three frames."""

from __future__ import annotations

import math
import re
from typing import Any

import pytest
from cia402_bench import Lockstep as Cia402Lockstep
from moteus_bench import Lockstep as MoteusLockstep
from odrive_bench import Lockstep as OdriveLockstep

from loader_rt.cli import main
from loader_rt.config import load_profile
from loader_rt.errors import ConfigError
from loader_rt.feel.supervision import EventKind, Phase
from loader_rt.messages import Axis
from loader_rt.plant.drive_faults import KINDS, parse_drive_fault

AT_S = 1.0  # drive time of the fault: every bench is engaged well before
BENCHES: dict[str, tuple[type[Any], str]] = {
    "odrive": (OdriveLockstep, "dms-pitch-odrive"),
    "moteus": (MoteusLockstep, "dms-pitch-moteus"),
    "cia402": (Cia402Lockstep, "dms-pitch-cia402"),
}


def _bench(protocol: str, kind: str) -> tuple[Any, Any]:
    fault = parse_drive_fault(f"{kind}@{AT_S:g}", protocol)
    cls, name = BENCHES[protocol]
    bench = cls(load_profile(name), silence=fault.silence, after_sample=fault.after_sample)
    fault.bind(bench.drive, [Axis.PITCH])
    bench.engage()
    assert bench.clock.now() < AT_S - 0.2
    return bench, fault


def _to_the_fault(bench: Any) -> None:
    """Frames up to the last one before the fault's time."""
    while bench.clock.now() + bench.period_s < AT_S - 1e-9:
        bench.frame()
    assert bench.phase is Phase.RUNNING


@pytest.mark.parametrize(("protocol", "kind", "named"), [
    ("odrive", "DRV_FAULT", "DRV_FAULT"),
    ("moteus", "33", "33 motor driver fault"),
    ("moteus", "over-temperature", "38 over temperature"),
    ("cia402", "0x2310", "EMCY 0x2310 (continuous over-current)"),
    ("cia402", "0x4310", "EMCY 0x4310 (excess temperature (drive))"),
])
def test_an_injected_error_is_latched_and_named(protocol: str, kind: str, named: str) -> None:
    bench, _ = _bench(protocol, kind)
    try:
        _to_the_fault(bench)
        frames = bench.until(lambda: bench.phase is Phase.SAFE, 10)
        assert frames <= 3 + 1, frames  # (the frame the fault falls in, then 3)
        hold = math.ceil(bench.loop.supervision.recover_hold_s / bench.period_s)
        bench.until(lambda: bench.phase is Phase.LATCHED, hold + 3)
        assert any(named in e.detail for e in bench.loop.events), \
            [e.detail for e in bench.loop.events]
        assert EventKind.REARM_HELD in [e.kind for e in bench.loop.events]
    finally:
        bench.close()


@pytest.mark.parametrize(("protocol", "kind"), [
    (protocol, kind) for protocol, kinds in KINDS.items() for kind in kinds.losses])
def test_an_injected_loss_is_safe_within_three_frames(protocol: str, kind: str) -> None:
    bench, _ = _bench(protocol, kind)
    try:
        _to_the_fault(bench)
        n = len(bench.loop.events)
        frames = bench.until(lambda: bench.phase is Phase.SAFE, 10)
        assert frames <= 3 + 1, frames
        assert EventKind.STATE_LOST in [e.kind for e in list(bench.loop.events)[n:]]
    finally:
        bench.close()


@pytest.mark.parametrize(("protocol", "spec", "message"), [
    ("odrive", "33@1", "an ODrive axis error"),
    ("moteus", "DRV_FAULT@1", "a moteus fault code"),
    ("moteus", "99@1", "a moteus fault code"),
    ("cia402", "0x8130@1", "not 0x8130"),
    ("cia402", "0x0100@1", "0x1000-0xFFFF"),
    ("cia402", "0xZZ@1", "an EMCY error code"),
    ("cia402", "0x2310@x", "not a time"),
    ("dbc", "DRV_FAULT@1", "--sensor-fault"),
])
def test_a_kind_the_drive_does_not_have_is_one_line(protocol: str, spec: str,
                                                    message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        parse_drive_fault(spec, protocol)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("argv", "message"), [
    (["--profile", "dms-pitch-moteus", "--protocol", "moteus", "--drive-fault",
      "DRV_FAULT@1"], "a moteus fault code"),
    (["--profile", "dms-pitch", "--drive-fault", "0x2310@1"], "--sensor-fault"),
])
def test_the_plant_refuses_them_before_it_opens_a_bus(
        capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    capsys.readouterr()
    assert main(["plant", *argv, "-i", "virtual", "-c", "drive-faults-cli", "--duration",
                 "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


@pytest.mark.parametrize(("spec", "after"), [
    ("heartbeat-lost@0.4", "no heartbeat"),
    ("DRV_FAULT@0.4", "the error bit"),
])
def test_the_plant_wires_the_fault_into_its_drive(spec: str, after: str) -> None:
    """``loader-rt plant --protocol odrive --drive-fault SPEC`` in this process on an
    in-process bus, no host: the drive's own heartbeats (every 10 ms, decoded as
    CANSimple) show the fault from its time on, not before."""
    from loader_rt.config import BusConfig
    from loader_rt.odrive import protocol as op
    from loader_rt.testing.recorder import BusRecorder

    channel = f"drive-fault-cli-{spec.split('@')[0]}"
    rec: BusRecorder[Any] = BusRecorder(BusConfig(interface="virtual", channel=channel),
                                        lambda f: f)
    try:
        assert main(["plant", "--protocol", "odrive", "--profile", "dms-pitch-odrive",
                     "-i", "virtual", "-c", channel, "--duration", "1.2",
                     "--drive-fault", spec]) == 0
    finally:
        rec.close()
    beats = [(r.frame.timestamp, op.decode(op.Firmware.V0_6, op.Cmd.HEARTBEAT,
                                           bytes(r.frame.data)))
             for r in rec.since(0) if not r.frame.is_extended_id
             and op.split_id(r.frame.arbitration_id) == (0, op.Cmd.HEARTBEAT)]
    assert len(beats) > 20
    t0 = beats[0][0]
    # (stamped when sent: a loaded machine sends a sample late, hence the margins)
    before = [hb for t, hb in beats if t - t0 < 0.3]
    late = [hb for t, hb in beats if t - t0 > 0.6]
    assert before and not any(hb.axis_error for hb in before)
    if after == "no heartbeat":
        assert late == []
    else:
        assert late and all(hb.axis_error & 0x20 for hb in late)  # DRV_FAULT (0.6)
