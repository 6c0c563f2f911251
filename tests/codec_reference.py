"""Independent reference for the codec tests: AUTOSAR CRC8-SAE-J1850 and E2E Profile 1.

Written from the AUTOSAR specifications (SWS CRC Library, Crc_CalculateCRC8;
PRS E2E Protocol, Profile 1 with data id mode BOTH), bit by bit and slowly, so
that the compiled ``autosar-e2e`` package the codec uses is checked against
something that shares no code with it.
"""

from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_XOR = 0xFF

# AUTOSAR SWS CRC Library, check values of Crc_CalculateCRC8 (SAE J1850)
AUTOSAR_CRC8_VECTORS = [
    ("00000000", 0x59),
    ("F20183", 0x37),
    ("0FAA0055", 0x79),
    ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB),
    ("926B55", 0x8C),
    ("FFFFFFFF", 0x74),
]


def crc8_sae_j1850(data: bytes, start_value: int = 0xFF, first_call: bool = True) -> int:
    """Crc_CalculateCRC8: poly 0x1D, initial 0xFF, final XOR 0xFF, chainable."""
    crc = 0xFF if first_call else start_value ^ CRC8_XOR
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC8_XOR


def e2e_p01_crc(frame: bytes, data_id: int) -> int:
    """E2E_P01Protect CRC for CRC offset 0: data id low byte, high byte, then bytes 1..n-1."""
    crc = crc8_sae_j1850(bytes([data_id & 0xFF]), 0xFF, first_call=False)
    crc = crc8_sae_j1850(bytes([data_id >> 8]), crc, first_call=False)
    crc = crc8_sae_j1850(frame[1:], crc, first_call=False)
    return crc ^ CRC8_XOR


def with_crc(frame: bytes, data_id: int) -> bytes:
    """``frame`` with byte 0 replaced by its reference Profile 1 CRC."""
    return bytes([e2e_p01_crc(frame, data_id)]) + bytes(frame[1:])
