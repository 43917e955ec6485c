"""End-to-end protection primitives: CRC-8/SAE-J1850 and a 4-bit rolling counter.

This is the automotive E2E pattern (AUTOSAR E2E profile 1 style): every protected frame
carries a counter that increments by one (mod 16) per transmission of that stream, and a CRC
over a data id (here the 29-bit CAN id) and the payload, so that the receiver can tell
corruption (CRC mismatch), loss (counter jumped by more than one), repetition (counter did not
move) and misrouting (the id is part of the CRC).

CRC-8/SAE-J1850: width 8, poly 0x1D, init 0xFF, no reflection, xorout 0xFF; the catalogue
check value ``crc8(b"123456789") == 0x4B``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

_POLY = 0x1D


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 of ``data`` (table driven, one lookup per byte)."""
    crc = 0xFF
    table = _TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


class CounterStatus(Enum):
    """What a received counter says about the stream it belongs to."""

    FIRST = "first"
    OK = "ok"
    DUPLICATE = "duplicate"
    LOST = "lost"


@dataclass
class CounterTracker:
    """Tracks the last counter per stream key and classifies each new one.

    A 4-bit counter cannot distinguish "lost 15 frames" from "repeated"; like AUTOSAR's
    ``MaxDeltaCounter`` the tracker reports a jump of 2..15 as loss of ``delta - 1`` frames
    and a delta of 0 as a duplicate (repeated or replayed frame).
    """

    modulus: int = 16
    _last: dict[object, int] = field(default_factory=dict)

    def check(self, key: object, counter: int) -> tuple[CounterStatus, int]:
        """Classify ``counter`` for stream ``key``; returns (status, frames lost)."""
        last = self._last.get(key)
        if last is None:
            self._last[key] = counter
            return CounterStatus.FIRST, 0
        delta = (counter - last) % self.modulus
        if delta == 0:
            return CounterStatus.DUPLICATE, 0
        self._last[key] = counter
        if delta == 1:
            return CounterStatus.OK, 0
        return CounterStatus.LOST, delta - 1

    def reset(self) -> None:
        self._last.clear()
