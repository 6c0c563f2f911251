"""Per-frame cost of the codec's compiled fast path against cantools' generic route.

    python tools/bench_codec.py [--number 20000] [--repeat 5]

For every message kind it prints microseconds per frame (best of ``--repeat``
runs of ``--number`` frames) for

- ``encode``: ``Codec.encode`` (values -> counter, E2E CRC, bytes)
- ``decode``: ``Codec.decode`` (bytes -> length, counter, CRC, range checks, dataclass)
- ``ct enc`` / ``ct dec``: the same work done through cantools' own
  ``Message.encode`` / ``Message.decode`` (strict, scaling) plus the same
  autosar-e2e calls and dataclass construction: the baseline,
- ``e2e``: the autosar-e2e protect + check calls alone,

and the ratio baseline / fast path. All figures come from the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import timeit
from collections.abc import Callable

import cantools
from e2e.p01 import e2e_p01_check, e2e_p01_protect

from loader_rt.codec import Codec, default_dbc_text
from loader_rt.messages import (
    Axis,
    CentreCommand,
    CommandMode,
    ControlCommand,
    ControlRequest,
    FeelTiming,
    ForceCommand,
    GradientCommand,
    LoaderState,
    Message,
)

SAMPLES: list[Message] = [
    LoaderState(Axis.PITCH, 0.1, -1.2345, 123.45, True, CommandMode.GRADIENT, False, False),
    ForceCommand(Axis.PITCH, -123.45),
    GradientCommand(Axis.PITCH, 1751.25, 171.04, -12.3),
    CentreCommand(Axis.PITCH, 0.012345),
    ControlCommand(Axis.PITCH, ControlRequest.ENGAGE, CommandMode.GRADIENT),
    FeelTiming(4464, 123.0, 57.0, 1, 3),
]

# field -> signal, as in the codec's binding (the baseline has to do this by hand)
_BINDING = {
    "position_m": "Position", "velocity_m_per_s": "Velocity", "force_n": "Force",
    "engaged": "Engaged", "mode": "Mode", "fault": "Fault", "watchdog_latched": "WatchdogLatched",
    "gradient_n_per_m": "Gradient", "damping_n_s_per_m": "Damping",
    "offset_force_n": "OffsetForce", "centre_m": "Centre", "request": "Request",
    "frame_counter": "FrameCounter", "wake_latency_us": "WakeLatency",
    "compute_us": "ComputeTime", "overruns": "Overruns", "missed": "Missed",
}


def _per_frame_us(fn: Callable[[], object], number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def _baseline(db: cantools.database.can.Database, codec: Codec,
              msg: Message) -> tuple[Callable[[], object], Callable[[], object]]:
    arb_id = codec.frame_id(type(msg), getattr(msg, "axis", None))
    dbc_msg = db.get_message_by_frame_id(arb_id)
    data_id = next(m.data_id for m in codec.messages() if m.frame_id == arb_id)
    assert data_id is not None
    fields = [f.name for f in dataclasses.fields(msg) if f.name != "axis"]
    axis = getattr(msg, "axis", None)
    types = {f: type(getattr(msg, f)) for f in fields}
    counter = [0]

    def encode() -> tuple[int, bytes]:
        values = {_BINDING[f]: (int(v) if isinstance(v, bool | enum.IntEnum) else v)
                  for f in fields for v in (getattr(msg, f),)}
        values["Crc"] = 0
        values["AliveCounter"] = counter[0]
        counter[0] = (counter[0] + 1) % 15
        buf = bytearray(dbc_msg.encode(values, scaling=True, strict=True))
        e2e_p01_protect(buf, data_id, increment_counter=False)
        return arb_id, bytes(buf)

    _, frame = encode()

    def decode() -> object:
        if not e2e_p01_check(bytearray(frame), data_id):
            raise ValueError("crc")
        values = dbc_msg.decode(frame, decode_choices=False, scaling=True)
        kwargs = {f: types[f](values[_BINDING[f]]) for f in fields}
        return type(msg)(axis, **kwargs) if axis is not None else type(msg)(**kwargs)

    return encode, decode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20_000, help="frames per timing run")
    parser.add_argument("--repeat", type=int, default=5, help="timing runs (best is kept)")
    args = parser.parse_args()

    db = cantools.database.load_string(default_dbc_text(), database_format="dbc", strict=True)
    codec = Codec()
    header = (f"{'message':<20} {'encode':>7} {'decode':>7} {'enc+dec':>8} {'e2e':>6}  "
              f"{'ct enc':>7} {'ct dec':>7} {'ct e+d':>7}  {'ratio':>6}")
    print("microseconds per frame, best of", args.repeat, "x", args.number)
    print(header)
    print("-" * len(header))
    totals = []
    for msg in SAMPLES:
        arb_id, frame = codec.encode(msg)
        info = next(m for m in codec.messages() if m.frame_id == arb_id)
        assert info.data_id is not None
        rx = Codec()

        def decode(rx: Codec = rx, arb_id: int = arb_id, frame: bytes = frame) -> object:
            rx.reset_counters()  # the same frame again would be a repeated counter
            return rx.decode(arb_id, frame)

        def e2e_only(frame: bytes = frame, data_id: int = info.data_id) -> bool:
            buf = bytearray(frame)
            e2e_p01_protect(buf, data_id, increment_counter=False)
            return e2e_p01_check(buf, data_id)

        def reset_only(rx: Codec = rx) -> None:
            rx.reset_counters()

        ct_encode, ct_decode = _baseline(db, codec, msg)
        assert ct_decode() == decode(), "baseline and codec disagree"
        enc = _per_frame_us(lambda msg=msg: codec.encode(msg), args.number, args.repeat)
        dec = (_per_frame_us(decode, args.number, args.repeat)
               - _per_frame_us(reset_only, args.number, args.repeat))
        e2e = _per_frame_us(e2e_only, args.number, args.repeat)
        ct_enc = _per_frame_us(ct_encode, args.number, args.repeat)
        ct_dec = _per_frame_us(ct_decode, args.number, args.repeat)
        totals.append((enc + dec, ct_enc + ct_dec))
        print(f"{info.name:<20} {enc:7.2f} {dec:7.2f} {enc + dec:8.2f} {e2e:6.2f}  "
              f"{ct_enc:7.2f} {ct_dec:7.2f} {ct_enc + ct_dec:7.2f}  "
              f"{(ct_enc + ct_dec) / (enc + dec):5.1f}x")
    fast = sum(t[0] for t in totals) / len(totals)
    base = sum(t[1] for t in totals) / len(totals)
    print("-" * len(header))
    print(f"{'mean':<20} {'':>7} {'':>7} {fast:8.2f} {'':>6}  {'':>7} {'':>7} {base:7.2f}  "
          f"{base / fast:5.1f}x")


if __name__ == "__main__":
    main()
