"""MAVLink 2 signing-key files, one format for both ends of the link.

A key file holds the 32-byte secret key as 64 hexadecimal digits (surrounding whitespace
ignored) or as exactly 32 raw bytes. ``firmware-sim heli`` and the ground station
read it with :func:`read_signing_key` (the only key reader in kestrel).
"""

from __future__ import annotations

import os
from pathlib import Path

from kestrel.cli import InputError

KEY_BYTES = 32


def read_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte signing key in ``path``; :class:`InputError` naming the file otherwise."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such signing key file")
    raw = p.read_bytes()
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if len(raw) == KEY_BYTES:
        return raw
    raise InputError(f"{p}: signing key must be 64 hex digits or 32 raw bytes "
                     f"(got {len(raw)} bytes)")


def check_signing_key(key: bytes | None) -> None:
    """:class:`InputError` unless ``key`` is None (no signing) or exactly 32 bytes."""
    if key is not None and len(key) != KEY_BYTES:
        raise InputError(f"signing key must be {KEY_BYTES} bytes")
