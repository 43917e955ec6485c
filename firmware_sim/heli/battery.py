"""The helicopter's battery as BATTERY_STATUS and SYS_STATUS report it, fed from outside.

The simulator has no battery model of its own: another process (the onboard battery monitor
of thesis chapter 4, through a gateway) sets the state with
:meth:`~firmware_sim.heli.sim.HeliSim.set_battery` or writes a JSON battery file
(:class:`BatteryFile`) that the vehicle polls once a wall second.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections import Counter
from pathlib import Path

log = logging.getLogger(__name__)


class BatteryState:
    """Remaining charge (%), voltage (V) and the standing warning, if any.

    A new non-empty warning is sent once as STATUSTEXT (severity WARNING, see
    :meth:`take_warning_text`) and clears the battery health bit of SYS_STATUS while it
    stands; ``None`` clears it."""

    def __init__(self, lock: threading.RLock) -> None:
        self._lock = lock
        self.remaining = 100
        self.voltage = 16.8
        self.warning: str | None = None
        self._pending_text: str | None = None

    def set(self, remaining_pct: float, voltage: float | None = None,
            warning: str | None = None) -> None:
        if not 0 <= remaining_pct <= 100:
            raise ValueError(f"remaining_pct must be within 0..100, got {remaining_pct}")
        with self._lock:
            if warning and warning != self.warning:
                self._pending_text = warning
            self.remaining = int(round(remaining_pct))
            if voltage is not None:
                self.voltage = voltage
            self.warning = warning or None

    def take_warning_text(self) -> str | None:
        """A new warning not sent yet (then it counts as sent), else None."""
        with self._lock:
            text, self._pending_text = self._pending_text, None
        return text


class BatteryFile:
    """Polls ``path`` once a (wall) second into ``battery``. Unreadable or malformed
    contents are counted (``stats['battery_file_errors']``) and ignored; an unchanged
    file (same modification time) is not read again."""

    def __init__(self, path: str | os.PathLike[str], battery: BatteryState,
                 stats: Counter[str]) -> None:
        self.path = Path(path)
        self.battery = battery
        self.stats = stats
        self._mtime: int | None = None
        self._next_poll = 0.0

    def poll(self, now: float) -> None:
        if now < self._next_poll:
            return
        self._next_poll = now + 1.0
        try:
            mtime = self.path.stat().st_mtime_ns
        except OSError:
            return  # not written yet
        if mtime == self._mtime:
            return
        self._mtime = mtime
        try:
            d = json.loads(self.path.read_text())
            warning = d.get("warning")
            self.battery.set(float(d["remaining_pct"]),
                             None if d.get("voltage") is None else float(d["voltage"]),
                             None if warning is None else str(warning))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            self.stats["battery_file_errors"] += 1
            log.warning("%s: bad battery state (%s)", self.path, exc)
