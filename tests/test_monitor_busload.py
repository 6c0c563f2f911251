"""CAN frame bit lengths: CRC-15, stuff bits, worst case, against independent methods."""

from __future__ import annotations

import random

import pytest

from loader_rt.monitor.busload import (
    can_crc15,
    classic_frame_bits,
    count_stuff_bits,
    fd_frame_bits,
    stuff_bits_worst_case,
)

# x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, with its x^15 term
GENERATOR = (1 << 15) | 0x4599


def crc15_long_division(bits: str) -> int:
    """The CRC as the remainder of bits * x^15 divided by the generator (textbook)."""
    value = int(bits + "0" * 15, 2) if bits else 0
    for shift in range(len(bits) - 1, -1, -1):
        if value >> (shift + 15) & 1:
            value ^= GENERATOR << shift
    return value


def stuff_by_insertion(bits: str) -> str:
    """Literally insert the complement after every five equal bits (ISO 11898-1 10.5)."""
    out: list[str] = []
    run_bit, run = "", 0
    for b in bits:
        out.append(b)
        run = run + 1 if b == run_bit else 1
        run_bit = b
        if run == 5:
            stuff = "1" if b == "0" else "0"
            out.append(stuff)
            run_bit, run = stuff, 1
    return "".join(out)


def frame_stream(arb_id: int, data: bytes) -> str:
    """SOF..CRC of a standard data frame, as a bit string, built field by field."""
    fields = "0" + format(arb_id, "011b") + "0" + "0" + "0" + format(len(data), "04b")
    fields += "".join(format(b, "08b") for b in data)
    return fields + format(crc15_long_division(fields), "015b")


def test_crc15_catalogue_check_value() -> None:
    # CRC-15/CAN in the CRC catalogue (reveng): check = 0x059E for ASCII "123456789"
    assert can_crc15(int.from_bytes(b"123456789", "big"), 72) == 0x059E


@pytest.mark.parametrize("nbits", [1, 7, 19, 27, 83], ids=lambda n: f"{n}bits")
def test_crc15_matches_polynomial_long_division(nbits: int) -> None:
    rng = random.Random(nbits)
    for _ in range(50):
        bits = "".join(rng.choice("01") for _ in range(nbits))
        assert can_crc15(int(bits, 2), nbits) == crc15_long_division(bits)


def test_all_zero_frame_hand_worked() -> None:
    # id 0, DLC 0: 19 dominant bits, CRC of zeros is 0 -> 34 zero bits in a row,
    # stuffed after every 5th: 6 stuff bits. 47 + 6 = 53; worst (34-1)//4 = 8 -> 55.
    bits = classic_frame_bits(0x000, b"")
    assert (bits.unstuffed, bits.actual, bits.worst) == (47, 53, 55)


def test_stuff_bit_joins_the_next_run() -> None:
    # 00000 1111 0000: the stuff bit after the zeros makes the ones a run of 5 -> stuffed too
    assert count_stuff_bits(int("000001111", 2), 9) == 2
    assert stuff_by_insertion("000001111") == "00000" "1" "1111" "0"
    # worst case: 5 equal, then runs of 4 after each stuff bit
    worst = "00000" + "1111" + "0000" + "1111"
    assert count_stuff_bits(int(worst, 2), len(worst)) == stuff_bits_worst_case(len(worst)) == 4


@pytest.mark.parametrize("dlc", range(9), ids=lambda d: f"dlc{d}")
def test_classic_frame_bits_against_independent_stuffing(dlc: int) -> None:
    rng = random.Random(dlc)
    for _ in range(40):
        arb_id = rng.randrange(0x800)
        data = bytes(rng.randrange(256) for _ in range(dlc))
        stream = frame_stream(arb_id, data)
        assert len(stream) == 34 + 8 * dlc
        stuffed = stuff_by_insertion(stream)
        bits = classic_frame_bits(arb_id, data)
        assert bits.unstuffed == 47 + 8 * dlc
        assert bits.actual == 47 + 8 * dlc + (len(stuffed) - len(stream))
        assert bits.worst == 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4
        assert bits.unstuffed <= bits.actual <= bits.worst


def test_worst_case_formula_is_reached_and_never_exceeded() -> None:
    # stuffing a region of n bits can never exceed (n-1)//4, and the pattern
    # 00000 1111 0000 1111 ... reaches it
    for n in range(1, 120):
        pattern = ("0" * 5 + "".join("1111" if i % 2 == 0 else "0000" for i in range(40)))[:n]
        inserted = len(stuff_by_insertion(pattern)) - n
        assert count_stuff_bits(int(pattern, 2), n) == inserted
        assert inserted == stuff_bits_worst_case(n)
    rng = random.Random(1)
    for _ in range(300):
        n = rng.randrange(1, 120)
        bits = "".join(rng.choice("0001") for _ in range(n))
        assert len(stuff_by_insertion(bits)) - n <= stuff_bits_worst_case(n)


def test_extended_frame_adds_20_bits() -> None:
    bits = classic_frame_bits(0x1ABCDEF, bytes(8), extended=True)
    assert bits.unstuffed == 67 + 64
    assert bits.worst == 67 + 64 + (54 + 64 - 1) // 4


def test_fd_frame_with_bitrate_switch_is_shorter_in_nominal_bits() -> None:
    slow = fd_frame_bits(64)
    fast = fd_frame_bits(64, bitrate_switch=True, nominal_bitrate=500_000,
                         data_bitrate=2_000_000)
    # data phase 1+4+512+4+21+7 = 549 bits; arbitration 17 + tail 13
    assert slow.unstuffed == 17 + 13 + 549
    assert fast.unstuffed == pytest.approx(17 + 13 + 549 / 4)
    assert fast.worst < slow.worst
