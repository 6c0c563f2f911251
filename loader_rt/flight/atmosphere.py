"""Standard atmosphere and airspeed relations for links that only send CAS.

FlightGear's FGNetFDM carries calibrated airspeed and altitude but no
dynamic pressure. With the ISA (ICAO Doc 7488, troposphere and lower
stratosphere) static pressure at the altitude, the subsonic pitot relations
give impact pressure, Mach number and the true dynamic pressure
``q = (gamma/2) p M^2``. Exact for an ISA atmosphere, subsonic flight.

Pure: no I/O.
"""

from __future__ import annotations

import math

P0_PA = 101_325.0
T0_K = 288.15
A0_M_PER_S = 340.294
LAPSE_K_PER_M = 0.0065
R_J_PER_KG_K = 287.05287
G0 = 9.80665
GAMMA = 1.4
TROPOPAUSE_M = 11_000.0


def isa_pressure_pa(altitude_m: float) -> float:
    """ISA static pressure at geopotential ``altitude_m`` (valid to 20 km)."""
    if altitude_m <= TROPOPAUSE_M:
        t = T0_K - LAPSE_K_PER_M * altitude_m
        return P0_PA * float((t / T0_K) ** (G0 / (LAPSE_K_PER_M * R_J_PER_KG_K)))
    p11 = isa_pressure_pa(TROPOPAUSE_M)
    t11 = T0_K - LAPSE_K_PER_M * TROPOPAUSE_M
    return p11 * math.exp(-G0 * (altitude_m - TROPOPAUSE_M) / (R_J_PER_KG_K * t11))


def impact_pressure_pa(calibrated_airspeed_m_per_s: float) -> float:
    """Subsonic impact pressure ``q_c`` for a calibrated airspeed."""
    v = calibrated_airspeed_m_per_s / A0_M_PER_S
    return P0_PA * (float((1.0 + 0.2 * v * v) ** 3.5) - 1.0)


def dynamic_pressure_from_cas_pa(calibrated_airspeed_m_per_s: float, altitude_m: float) -> float:
    """True dynamic pressure from CAS and altitude in an ISA atmosphere (subsonic)."""
    p = isa_pressure_pa(altitude_m)
    qc = impact_pressure_pa(max(0.0, calibrated_airspeed_m_per_s))
    mach_sq = 5.0 * (float((qc / p + 1.0) ** (2.0 / 7.0)) - 1.0)
    return 0.5 * GAMMA * p * mach_sq
