"""CAN FD frame facts, written once: its data lengths and the time a frame takes on
the bus (ISO 11898-1:2015). Pure; the bus budget (:mod:`loader_rt.rates`), the
monitor's bus load (:mod:`loader_rt.monitor.busload`), the in-process bus and the
moteus protocol read them."""

from __future__ import annotations

from typing import NamedTuple

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths a CAN FD frame can have (DLC 0..15)."""


def fd_length(n: int) -> int:
    """The shortest CAN FD data length that holds ``n`` bytes (``ValueError`` above 64)."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"a CAN FD frame carries at most 64 bytes, got {n!r}")


def stuff_bits_worst_case(stuffed_region_bits: int) -> int:
    """Most stuff bits a region of this many bits can need: ``(bits - 1) // 4``."""
    return max(0, (stuffed_region_bits - 1) // 4)


class FdTime(NamedTuple):
    """A CAN FD frame's length in nominal bit times."""

    unstuffed: float
    stuffed: float
    """With the dynamic stuff bits at their worst case."""


def fd_frame_time(data_length: int, *, extended: bool = False, bitrate_switch: bool = False,
                  nominal_bitrate: float = 1_000_000, data_bitrate: float | None = None
                  ) -> FdTime:
    """Approximate length of a CAN FD frame, in nominal bit times.

    Arbitration phase (nominal rate): SOF, identifier (+ SRR, IDE, 18 bits if
    extended), RRS, IDE, FDF, res, BRS, then CRC delimiter, ACK slot and delimiter, EOF
    and intermission. Data phase (at the data rate with the bit-rate switch): ESI, DLC,
    data, stuff count (4), CRC-17 (<= 16 bytes) or CRC-21 with its fixed stuff bits (6
    or 7). Dynamic stuff bits (SOF to the end of the data) are taken at their worst case
    and split between the phases in proportion to their length (the real count would
    need the FD CRCs). A length that is not one of :data:`FD_LENGTHS` is rounded up (at
    most 64).
    """
    n = fd_length(min(data_length, 64))
    arbitration = (1 + 11 + 1 + 1 + 1 + 1 + 1) + (19 if extended else 0)
    tail = 1 + 2 + 7 + 3
    crc_bits, fixed_stuff = (17, 6) if n <= 16 else (21, 7)
    data_phase = 1 + 4 + 8 * n + 4 + crc_bits + fixed_stuff
    dynamic = stuff_bits_worst_case(arbitration + 1 + 4 + 8 * n)
    ratio = 1.0
    if bitrate_switch and data_bitrate:
        ratio = nominal_bitrate / data_bitrate
    share = data_phase / (arbitration + data_phase)
    unstuffed = arbitration + tail + data_phase * ratio
    return FdTime(unstuffed, unstuffed + dynamic * (1 - share) + dynamic * share * ratio)


__all__ = ["FD_LENGTHS", "FdTime", "fd_frame_time", "fd_length", "stuff_bits_worst_case"]
