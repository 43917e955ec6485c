"""The ground-station heartbeat failsafe (ArduCopter's FS_GCS_ENABLE / FS_GCS_TIMEOUT).

After FS_GCS_TIMEOUT wall seconds without a valid ground-station HEARTBEAT — only once a
ground station has been heard, as ArduCopter — the flying helicopter hovers for
``hover_s``, then returns to launch (RTL). A heartbeat clears it. The HEARTBEAT's
system_status is MAV_STATE_CRITICAL while it stands.
"""

from __future__ import annotations

import time
from typing import Any

from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.vehicle import LAND, RTL
from kestrel.mavlink import events
from kestrel.mavlink.dialect import mavlink


class GcsFailsafe:
    """``stage`` is "" (none), "hover" or "rtl"; ``last_heartbeat`` the wall time
    (``time.monotonic()``) of the last valid ground-station HEARTBEAT, None before one."""

    def __init__(self, ctx: HeliContext, hover_s: float) -> None:
        self.ctx = ctx
        self.hover_s = float(hover_s)
        self.stage = ""
        self.last_heartbeat: float | None = None
        self._since = 0.0

    def on_heartbeat(self, msg: Any) -> None:
        """HEARTBEAT handler: a ground station's heartbeat keeps the failsafe away."""
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        self.last_heartbeat = time.monotonic()
        if self.stage:
            self.ctx.texts.put(events.FAILSAFE_CLEARED(), events.FAILSAFE_CLEARED.severity)
            self.stage = ""

    def mode_accepted(self, mode: int) -> None:
        """A ground station changed the mode: it is in control again (unless it chose RTL)."""
        if mode != RTL:
            self.stage = ""

    def check(self, now: float) -> None:
        """Advance the failsafe to wall time ``now``."""
        ctx = self.ctx
        if not ctx.params["FS_GCS_ENABLE"] or self.last_heartbeat is None:
            return
        with ctx.lock:
            v = ctx.vehicle
            silent = now - self.last_heartbeat
            if not self.stage:
                if silent > ctx.params["FS_GCS_TIMEOUT"] and v.flying and v.mode not in (
                        RTL, LAND):
                    self.stage = "hover"
                    self._since = now
                    v.hover()
                    ctx.texts.put(events.FAILSAFE_HOVER(silent_s=silent),
                                  events.FAILSAFE_HOVER.severity)
            elif self.stage == "hover" and now - self._since >= self.hover_s:
                self.stage = "rtl"
                v.set_mode(RTL)
                ctx.texts.put(events.FAILSAFE_RTL(), events.FAILSAFE_RTL.severity)
