"""MAVLink 2 signing keys for the ground station.

Key file format (the same as ``firmware-sim heli --signing-key-file``, defined once in
:mod:`firmware_sim.heli.signing_key`): 64 hexadecimal digits or exactly 32 raw bytes.
"""

from __future__ import annotations

from firmware_sim.heli.signing_key import KEY_BYTES
from firmware_sim.heli.signing_key import read_signing_key as read_key

__all__ = ["KEY_BYTES", "read_key"]
