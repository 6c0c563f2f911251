"""CAN FD frame facts, written once: its data lengths and the time a frame takes on
the bus (ISO 11898-1:2015). Pure; the bus budget (:mod:`loader_rt.rates`), the
in-process bus and the moteus protocol read them."""

from __future__ import annotations

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths a CAN FD frame can have (DLC 0..15, ISO 11898-1:2015)."""


def fd_length(n: int) -> int:
    """The shortest CAN FD data length that holds ``n`` bytes (``ValueError`` above 64)."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"a CAN FD frame carries at most 64 bytes, got {n!r}")


def fd_frame_bits(length: int, *, bitrate_bit_per_s: float, data_bitrate_bit_per_s: float,
                  extended: bool = True, worst_case: bool = False) -> float:
    """Time a CAN FD data frame occupies on the bus, in bits of the nominal rate.

    Parameters
    ----------
    length
        Data length, one of :data:`FD_LENGTHS`.
    bitrate_bit_per_s, data_bitrate_bit_per_s
        The nominal (arbitration) and data phase bit rates; a data rate above the
        nominal one means the frame switches (BRS), equal means it does not.
    extended
        A 29-bit id.
    worst_case
        Add the worst-case number of dynamic stuff bits.

    Returns
    -------
    float
        Nominal phase: SOF, the id (11, or 11 + SRR + IDE + 18), RRS, IDE/FDF, res, BRS
        (17 or 36 bits) and ACK, its delimiter, EOF and the interframe space (12 bits);
        data phase, at the data rate: ESI, DLC (5), ``8 length``, the stuff count (4),
        the CRC (17 bits up to 16 bytes, else 21) and its delimiter, with the fixed
        stuff bits of the CRC field (one per 4 bits: 6 or 7). The dynamic stuffing
        (worst case one per 4 bits, SOF to the end of the data) is counted in the
        phase its bits are in.
    """
    if length not in FD_LENGTHS:
        raise ValueError(f"a CAN FD data length is one of {FD_LENGTHS}, got {length!r}")
    if not data_bitrate_bit_per_s >= bitrate_bit_per_s > 0:
        raise ValueError("the data bit rate must be at least the nominal one, both positive")
    arbitration = 36 if extended else 17
    crc = 17 if length <= 16 else 21
    data = 5 + 8 * length + 4 + crc + 1 + (6 if crc == 17 else 7)
    nominal = arbitration + 12
    data_bits = float(data)
    if worst_case:
        nominal += (arbitration - 1) // 4
        data_bits += (5 + 8 * length) // 4
    return nominal + data_bits * bitrate_bit_per_s / data_bitrate_bit_per_s


__all__ = ["FD_LENGTHS", "fd_frame_bits", "fd_length"]
