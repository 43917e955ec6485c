"""pymavlink as both ends use it: MAVLink 2 wire format, the ``common`` message set.

Importing this module selects MAVLink 2 (``MAVLINK20=1``) before pymavlink is loaded, so every
connection opened with :func:`kestrel.mavlink.connection.open_connection` speaks MAVLink 2
(signing needs it). ``mavlink`` is the generated dialect module (constants, enums, message
classes); ``mavutil`` the connection library.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink


def as_text(value: str | bytes) -> str:
    """A MAVLink ``char[]`` field as text (pymavlink gives ``str`` or ``bytes``), without the
    NUL padding."""
    text = value if isinstance(value, str) else value.decode(errors="replace")
    return text.rstrip("\x00")


__all__ = ["mavlink", "mavutil", "as_text"]
