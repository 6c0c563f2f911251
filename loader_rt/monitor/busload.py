"""Bit length of CAN frames on the wire, and the bus load they make.

What is counted (ISO 11898-1 classic CAN, 11-bit identifier), in bits:

====================  ====  =============================================
SOF                      1
identifier              11
RTR, IDE, r0             3
DLC                      4
data                  8*n   (n = data bytes; 0 for a remote frame)
CRC sequence            15   CAN CRC-15, polynomial 0x4599, initial value 0
CRC delimiter            1
ACK slot, delimiter      2
EOF                      7
intermission (IFS)       3
====================  ====  =============================================

= ``47 + 8 n`` bits without stuff bits (:func:`loader_rt.codec.frame_bits`, the
one formula the DBC's bus-load figures use too; this module adds the real
stuff bits of each frame). A remote frame has no data field but its DLC is
sent as it is: it counts ``47`` bits whatever the DLC, and the DLC's bits
enter the stuffing. Bit stuffing (a complementary bit
after five equal bits) applies from SOF to the end of the CRC sequence,
``34 + 8 n`` bits, so it adds at most ``(34 + 8 n - 1) // 4`` bits (worst
case); the *actual* number is found by building the frame's real bit stream
(with its real CRC-15) and stuffing it. Extended (29-bit) frames add SRR, IDE
and 18 identifier bits: ``67 + 8 n`` bits, stuffed region ``54 + 8 n``.

CAN FD frames are approximated (see :func:`fd_frame_bits`): arbitration and
data phases are counted separately, the data phase scaled to nominal bit
times by the bit-rate ratio when the bit-rate switch is on, and the dynamic
stuff bits are taken as the worst case for both "typical" and "worst".
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from loader_rt.codec import frame_bits
from loader_rt.fd import fd_frame_time, stuff_bits_worst_case

__all__ = [
    "CAN_CRC15_POLY",
    "FrameBits",
    "can_crc15",
    "classic_frame_bits",
    "count_stuff_bits",
    "fd_frame_bits",
    "stuff_bits_worst_case",
    "wire_bits",
]

CAN_CRC15_POLY = 0x4599
"""x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (ISO 11898-1, 10.4.2.6)."""

def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ CAN_CRC15_POLY) if crc & 0x4000 else (crc << 1)
            crc &= 0x7FFF
        table.append(crc)
    return tuple(table)


_CRC15_TABLE = _crc15_table()


def can_crc15(bits: int, nbits: int) -> int:
    """CAN CRC-15 of the ``nbits``-long bit string ``bits``.

    Parameters
    ----------
    bits
        The bit stream as an integer, first bit on the wire most significant.
    nbits
        Number of bits in the stream (leading zero bits count).

    Returns
    -------
    int
        The 15-bit CRC sequence. With initial value 0, leading zero bits do not
        change the CRC, so the stream is left-padded to whole bytes and run
        through a byte table.
    """
    nbytes = (nbits + 7) // 8
    crc = 0
    for byte in bits.to_bytes(nbytes, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15_TABLE[((crc >> 7) ^ byte) & 0xFF]
    return crc


_RUNS = re.compile(r"0+|1+")


def count_stuff_bits(bits: int, nbits: int) -> int:
    """Stuff bits the transmitter inserts into the ``nbits``-long stream ``bits``.

    A stuff bit (the complement) follows every five consecutive equal bits,
    stuff bits included; the stuff bit therefore starts the next run.
    """
    stuffed = 0
    carry = 0  # 1 when a stuff bit equal to this run's value precedes it
    for run in _RUNS.findall(format(bits, f"0{nbits}b")):
        n = len(run) + carry
        k = n // 5
        stuffed += k
        carry = 1 if k and n % 5 == 0 else 0
    return stuffed


@dataclass(frozen=True, slots=True)
class FrameBits:
    """Length of one frame on the bus, in nominal bit times."""

    unstuffed: float
    """SOF to the end of the intermission, no stuff bits."""
    actual: float
    """With the stuff bits this frame really needs ("typical")."""
    worst: float
    """With the most stuff bits a frame of this length can need."""


def classic_frame_bits(
    arbitration_id: int,
    data: bytes,
    *,
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> FrameBits:
    """Bit length of a classic CAN frame (see the module docstring for the fields).

    Parameters
    ----------
    arbitration_id
        11-bit (or with ``extended`` 29-bit) identifier.
    data
        Payload, at most 8 bytes (ignored for a remote frame).
    extended
        29-bit identifier format.
    remote
        Remote frame: RTR recessive, no data field.
    dlc
        DLC field value; defaults to ``len(data)``.
    """
    n = 0 if remote else len(data)
    code = n if dlc is None else dlc
    rtr = 1 if remote else 0
    if extended:
        # SOF, ID-A(11), SRR=1, IDE=1, ID-B(18), RTR, r1=0, r0=0, DLC(4)
        head = (((arbitration_id >> 18) & 0x7FF) << 27) | (0b11 << 25)
        head |= (arbitration_id & 0x3FFFF) << 7 | (rtr << 6) | (code & 0xF)
        head_bits = 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4
        tail_bits = 1 + 2 + 7 + 3
    else:
        # SOF, ID(11), RTR, IDE=0, r0=0, DLC(4)
        head = ((arbitration_id & 0x7FF) << 7) | (rtr << 6) | (code & 0xF)
        head_bits = 1 + 11 + 1 + 1 + 1 + 4
        tail_bits = 1 + 2 + 7 + 3
    payload = int.from_bytes(data[:n], "big") if n else 0
    stream = (head << (8 * n)) | payload
    nbits = head_bits + 8 * n
    crc = can_crc15(stream, nbits)
    region = (stream << 15) | crc
    region_bits = nbits + 15
    # the codec's formula for the 11-bit frame, plus SRR, IDE and 18 id bits if extended
    unstuffed = frame_bits(n) + (20 if extended else 0)
    assert unstuffed == region_bits + tail_bits
    return FrameBits(
        unstuffed=unstuffed,
        actual=unstuffed + count_stuff_bits(region, region_bits),
        worst=unstuffed + stuff_bits_worst_case(region_bits),
    )


def fd_frame_bits(
    data_length: int,
    *,
    extended: bool = False,
    bitrate_switch: bool = False,
    nominal_bitrate: int = 1_000_000,
    data_bitrate: int | None = None,
) -> FrameBits:
    """Approximate length of a CAN FD frame, in nominal bit times
    (:func:`loader_rt.fd.fd_frame_time`, the rule the bus budget uses too); its dynamic
    stuff bits at their worst case for "actual" and "worst" alike."""
    t = fd_frame_time(data_length, extended=extended, bitrate_switch=bitrate_switch,
                      nominal_bitrate=nominal_bitrate, data_bitrate=data_bitrate)
    return FrameBits(unstuffed=t.unstuffed, actual=t.stuffed, worst=t.stuffed)


def wire_bits(
    arbitration_id: int,
    data: bytes,
    *,
    extended: bool = False,
    remote: bool = False,
    fd: bool = False,
    bitrate_switch: bool = False,
    dlc: int | None = None,
    nominal_bitrate: int = 1_000_000,
    data_bitrate: int | None = None,
) -> FrameBits:
    """Bits any frame occupies: :func:`classic_frame_bits` or :func:`fd_frame_bits`.

    ``dlc`` is the DLC field of a remote frame (python-can's ``Message.dlc``).
    """
    if fd:
        return fd_frame_bits(
            len(data),
            extended=extended,
            bitrate_switch=bitrate_switch,
            nominal_bitrate=nominal_bitrate,
            data_bitrate=data_bitrate,
        )
    return classic_frame_bits(arbitration_id, data, extended=extended, remote=remote,
                              dlc=dlc if remote else None)
