"""End-to-end protection primitives: CRC-8/SAE-J1850 and a 4-bit rolling counter.

This is the automotive E2E pattern (AUTOSAR E2E profile 1 style): every protected frame
carries a counter that increments by one (mod 16) per transmission of that stream, and a CRC
over a data id (here the 29-bit CAN id) and the payload, so that the receiver can tell
corruption (CRC mismatch), loss (counter jumped by 2 .. ``max_delta``), repetition (counter did
not move), a stale or replayed frame (counter jumped by more than ``max_delta``: AUTOSAR's
``WRONGSEQUENCE``) and misrouting (the id is part of the CRC).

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
    STALE = "stale"


@dataclass
class CounterTracker:
    """Tracks the last counter per stream key and classifies each new one.

    With ``delta = (counter - last) mod modulus`` (AUTOSAR E2E profile 1's ``DeltaCounter``):
    0 is a duplicate (a repeated frame), 1 is in order, 2 .. ``max_delta`` (AUTOSAR's
    ``MaxDeltaCounter``) is in order after ``delta - 1`` lost frames, anything larger is
    *stale*: a frame from earlier in the stream (a replay, a frame delayed past its
    successors) is rejected and the last counter kept. A 4-bit counter cannot tell an old
    frame from a long loss, so a stream whose sender really lost more than ``max_delta - 1``
    frames is re-synchronised after ``resync_after`` stale frames in order among themselves
    (the loss then counts as ``delta - 1`` against the last accepted frame). A replay whose
    counter happens to land in 1 .. ``max_delta`` ahead (an earlier frame
    ``modulus - max_delta`` .. ``modulus - 1`` frames old) looks like a valid frame: no
    counter of this width can catch it.

    ``max_delta = 4`` and ``resync_after = 3`` are kestrel's choices (AUTOSAR leaves both to
    the configuration): up to three frames of one stream may be lost in a row.
    """

    modulus: int = 16
    max_delta: int = 4
    resync_after: int = 3
    _last: dict[object, int] = field(default_factory=dict)
    _stale: dict[object, tuple[int, int]] = field(default_factory=dict)

    def check(self, key: object, counter: int) -> tuple[CounterStatus, int]:
        """Classify ``counter`` for stream ``key``; returns (status, frames lost)."""
        last = self._last.get(key)
        if last is None:
            self._last[key] = counter
            return CounterStatus.FIRST, 0
        delta = (counter - last) % self.modulus
        if delta == 0:
            return CounterStatus.DUPLICATE, 0
        if delta > self.max_delta:
            return self._stale_frame(key, counter, delta)
        self._stale.pop(key, None)
        self._last[key] = counter
        if delta == 1:
            return CounterStatus.OK, 0
        return CounterStatus.LOST, delta - 1

    def _stale_frame(self, key: object, counter: int, delta: int) -> tuple[CounterStatus, int]:
        prev = self._stale.get(key)
        run = prev[1] + 1 if prev is not None and (counter - prev[0]) % self.modulus == 1 else 1
        if run >= self.resync_after:  # a sequence of its own: the sender lost many frames
            self._stale.pop(key, None)
            self._last[key] = counter
            return CounterStatus.LOST, delta - 1
        self._stale[key] = (counter, run)
        return CounterStatus.STALE, 0

    def reset(self) -> None:
        self._last.clear()
        self._stale.clear()
