"""How a target the vehicle's camera sees is named and reported on the link.

Each world step the vehicle reports every target in view as ADSB_VEHICLE (emitter
ADSB_EMITTER_TYPE_POINT_OBSTACLE): ICAO address :func:`icao_for` of the track id, callsign
:func:`callsign_for` of its index in the episode (``TGT01`` …), squawk
:data:`REPORT_SQUAWK`; an alert-network announcement (thesis §3.3.3) has squawk
:data:`ALERT_SQUAWK` and a valid velocity (:func:`encode_velocity`). The ground station
decodes with :func:`target_index` and :func:`decode_velocity`.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

CALLSIGN_PREFIX = "TGT"
REPORT_SQUAWK = 0   # a camera report: position only
ALERT_SQUAWK = 1    # an alert-network announcement: true position and velocity


def icao_for(track_id: str) -> int:
    """Stable made-up 24-bit ICAO address of a target: CRC-32 of the track id, low 24 bits
    (never 0, which ADS-B reserves)."""
    return (zlib.crc32(track_id.encode()) & 0xFFFFFF) or 1


def callsign_for(index: int) -> str:
    """Callsign of the episode's target ``index`` (0-based): ``TGT01``, ``TGT02``, …"""
    return f"{CALLSIGN_PREFIX}{index + 1:02d}"


def target_index(callsign: str) -> int:
    """The 0-based target index of a callsign from :func:`callsign_for` (ValueError if it is
    not one)."""
    if not callsign.startswith(CALLSIGN_PREFIX) or not callsign[3:].isdigit():
        raise ValueError(f"not a target callsign: {callsign!r}")
    return int(callsign[3:]) - 1


def encode_velocity(v_xy: np.ndarray) -> tuple[int, int]:
    """World-frame velocity (x east, y north, m/s) → ADSB_VEHICLE ``(hor_velocity`` cm/s,
    ``heading`` cdeg clockwise from north)."""
    hv = int(min(65535, round(math.hypot(v_xy[0], v_xy[1]) * 100)))
    hdg = int(round(math.degrees(math.atan2(v_xy[0], v_xy[1])) % 360 * 100)) % 36000
    return hv, hdg


def decode_velocity(hor_velocity: int, heading: int) -> np.ndarray:
    """Inverse of :func:`encode_velocity`: world-frame velocity (x east, y north, m/s)."""
    sp, hdg = hor_velocity / 100.0, np.radians(heading / 100.0)
    return np.array([sp * np.sin(hdg), sp * np.cos(hdg)])
