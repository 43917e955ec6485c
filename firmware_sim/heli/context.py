"""What the parts of the simulated vehicle's endpoint share: the simulated clock, the
STATUSTEXT queue, the vehicle, its parameters, the link and the counters.

Time. The vehicle and the world run in *simulated* time (:class:`SimClock`), advancing
``speedup`` × wall time; ``time_boot_ms`` / ``time_usec`` fields and the ``.tlog``
timestamps are simulated time (the tlog's epoch is the wall clock at start). *Link* timing
is wall clock: message rates, the GCS-heartbeat failsafe timeout and its hover period.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from firmware_sim.heli.params import ParamStore
from firmware_sim.heli.vehicle import Vehicle
from kestrel.geo import GeoOrigin
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.events import split_text


class SimClock:
    """Simulated time ``t_s`` (seconds since start) and its MAVLink encodings."""

    def __init__(self) -> None:
        self.t_s = 0.0
        self.epoch_usec = int(time.time() * 1e6)

    def usec(self) -> int:
        """Unix time in µs of the simulated instant (``time_usec``, tlog timestamps)."""
        return self.epoch_usec + int(self.t_s * 1e6)

    def time_boot_ms(self) -> int:
        """``time_boot_ms``: simulated milliseconds since start (wrapping at 2³²)."""
        return int(round(self.t_s * 1000)) & 0xFFFFFFFF


class TextQueue:
    """STATUSTEXT waiting to be sent, as (MAV_SEVERITY, text ≤ 50 characters) pairs."""

    def __init__(self, lock: threading.RLock) -> None:
        self._lock = lock
        self._pending: list[tuple[int, str]] = []

    def put(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Queue ``text`` (longer text is split into 50-character pieces)."""
        with self._lock:
            self._pending.extend((severity, piece) for piece in split_text(text))

    def take(self) -> list[tuple[int, str]]:
        """Everything queued, emptying the queue."""
        with self._lock:
            pending, self._pending = self._pending, []
        return pending


@dataclass
class HeliContext:
    """The shared state. ``lock`` guards the vehicle against the threads that read it
    (:meth:`~firmware_sim.heli.sim.HeliSim.snapshot`); ``conn`` is the open pymavlink
    connection (None until the endpoint opens it)."""

    vehicle: Vehicle
    params: ParamStore
    origin: GeoOrigin
    sysid: int
    compid: int
    clock: SimClock = field(default_factory=SimClock)
    stats: Counter[str] = field(default_factory=Counter)
    lock: threading.RLock = field(default_factory=threading.RLock)
    texts: TextQueue = field(init=False)
    conn: Any = None

    def __post_init__(self) -> None:
        self.texts = TextQueue(self.lock)

    @property
    def mav(self) -> Any:
        """The connection's message sender (``mav.<message>_send``)."""
        return self.conn.mav

    def addressed_to_us(self, msg: Any) -> bool:
        """Whether ``msg``'s target system/component (if any) is this vehicle or broadcast."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)
