"""CAN plumbing shared by every kestrel process that touches the bus.

* :mod:`kestrel.can.bus` -- the one bus factory (``--can-interface/--can-channel`` or
  python-can's own configuration).
* :mod:`kestrel.can.codec` -- DBC-defined frames (``kestrel.dbc``) encoded and decoded with
  cantools, with a rolling counter and CRC-8 on the frames that matter.
* :mod:`kestrel.can.e2e` -- the end-to-end protection primitives (CRC-8/SAE-J1850, counters).
"""

from kestrel.can.bus import BusConfigError, add_can_arguments, open_bus, socketcan_available
from kestrel.can.codec import DBC_PATH, DecodedFrame, FrameCodec, FrameStats

__all__ = [
    "DBC_PATH",
    "BusConfigError",
    "DecodedFrame",
    "FrameCodec",
    "FrameStats",
    "add_can_arguments",
    "open_bus",
    "socketcan_available",
]
