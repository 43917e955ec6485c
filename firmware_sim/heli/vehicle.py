"""Flight modes, arming and guidance of the simulated helicopter (ArduCopter semantics, no I/O).

Modes carry ArduCopter's custom_mode numbers so ground stations name them: 0 STABILIZE (the
simulated pilot holds position), 4 GUIDED (position / velocity targets from the ground
station), 6 RTL (climb to at least RTL_ALT, fly home, land, disarm), 9 LAND (descend at
LAND_SPEED, disarm on touchdown). Every state-changing request returns a MAV_RESULT value so
the endpoint can acknowledge it truthfully.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_sim.heli.params import ParamStore
from firmware_sim.world.world import Helicopter
from kestrel.mavlink import events

STABILIZE, GUIDED, RTL, LAND = 0, 4, 6, 9
MODE_NAMES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", RTL: "RTL", LAND: "LAND"}
#: ArduCopter modes that exist but this simulator does not fly (→ MAV_RESULT_UNSUPPORTED)
ARDUCOPTER_OTHER_MODES = {1, 2, 3, 5, 7, 8, 11, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23,
                          24, 25, 26, 27, 28, 29}

# MAV_RESULT values the vehicle answers with
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 to force


class Vehicle:
    """Helicopter + mode logic. Positions in the world frame (x east, y north, m)."""

    def __init__(self, home_xy: np.ndarray, params: ParamStore, *, airborne: bool = True,
                 altitude_m: float = 50.0, fence: tuple[float, float, float, float] | None
                 = None) -> None:
        self.params = params
        self.home_xy = np.asarray(home_xy, dtype=float).reshape(2).copy()
        self.heli = Helicopter(self.home_xy, alt_m=altitude_m if airborne else 0.0,
                               speed_ms=params["WPNAV_SPEED"] / 100.0,
                               climb_ms=params["WPNAV_SPEED_UP"] / 100.0)
        self.armed = bool(airborne)
        self.mode = STABILIZE
        self.fence = fence
        self.events: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for STATUSTEXT
        self._rtl_phase = ""

    # -- state ----------------------------------------------------------------------------
    @property
    def flying(self) -> bool:
        return self.armed and self.heli.alt_m > 0.05

    @property
    def landed(self) -> bool:
        return self.heli.alt_m <= 0.05

    def inside_fence(self, xy: np.ndarray) -> bool:
        if self.fence is None:
            return True
        x0, y0, x1, y1 = self.fence
        return bool(x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1)

    def teleport(self, xy: np.ndarray) -> None:
        """Place the helicopter (new episode of the simulated world), hovering there."""
        self.heli.xy = np.asarray(xy, dtype=float).reshape(2).copy()
        self.heli.hold()

    def _event(self, fmt: events.TextFormat, **fields: float | str) -> None:
        """Queue a STATUSTEXT of format ``fmt`` for the endpoint to send."""
        self.events.append((fmt.severity, fmt(**fields)))

    def apply_params(self) -> None:
        self.heli.speed_ms = self.params["WPNAV_SPEED"] / 100.0
        if self.mode != LAND and self._rtl_phase != "land":
            self.heli.climb_ms = self.params["WPNAV_SPEED_UP"] / 100.0

    # -- requests (each returns a MAV_RESULT) ----------------------------------------------
    def set_mode(self, mode: int) -> int:
        if mode not in MODE_NAMES:
            return UNSUPPORTED if mode in ARDUCOPTER_OTHER_MODES else DENIED
        if mode == self.mode:
            return ACCEPTED
        self.mode = mode
        self._rtl_phase = ""
        self.apply_params()
        if mode in (STABILIZE, GUIDED):
            self.heli.hold()
        elif mode == RTL:
            self._rtl_phase = "climb"
            self.heli.set_target(None, max(self.heli.alt_m, self.params["RTL_ALT"] / 100.0))
        elif mode == LAND:
            self._start_descent()
        return ACCEPTED

    def arm(self, arm: bool, force: bool = False) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if self.mode not in (STABILIZE, GUIDED):
                self._event(events.ARM_REFUSED, mode=MODE_NAMES[self.mode])
                return FAILED
            self.armed = True
            self._event(events.ARMED)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self.flying and not force:
            self._event(events.DISARM_REFUSED)
            return DENIED
        self.armed = False
        self.heli.alt_m = 0.0
        self.heli.hold()
        self._event(events.DISARMED)
        return ACCEPTED

    def takeoff(self, alt_m: float) -> int:
        if self.mode != GUIDED or not self.armed or not self.landed:
            return FAILED
        if not (alt_m > 0):
            return DENIED
        self.heli.set_target(self.heli.xy, alt_m)
        self._event(events.TAKEOFF, alt_m=alt_m)
        return ACCEPTED

    def goto(self, xy: np.ndarray | None, alt_m: float | None = None) -> int:
        """GUIDED position target (world frame); alt ``None`` keeps the current target."""
        if self.mode != GUIDED:
            return FAILED
        if not self.flying:
            return FAILED
        if xy is not None and not self.inside_fence(xy):
            self._event(events.FENCE_REJECTED)
            return DENIED
        self.heli.set_target(xy, alt_m if alt_m is None or alt_m > 0.5 else None)
        return ACCEPTED

    def velocity(self, v_xy: np.ndarray, now_s: float) -> int:
        """GUIDED velocity target for 3 s (ArduCopter's guided velocity timeout)."""
        if self.mode != GUIDED or not self.flying:
            return FAILED
        self.heli.set_velocity(v_xy, now_s + 3.0)
        return ACCEPTED

    def hover(self) -> None:
        self.heli.hold()

    # -- dynamics --------------------------------------------------------------------------
    def _start_descent(self) -> None:
        self.heli.climb_ms = self.params["LAND_SPEED"] / 100.0
        self.heli.set_target(self.heli.xy, 0.0)

    def advance(self, dt_s: float, t_s: float) -> None:
        if not self.armed:
            self.heli.vel_xy = np.zeros(2)
            return
        self.heli.advance(dt_s, t_s)
        if self.mode == RTL:
            if self._rtl_phase == "climb" and abs(self.heli.alt_m - self.heli.target_alt_m) < 0.1:
                self._rtl_phase = "return"
                self.heli.set_target(self.home_xy, None)
            elif self._rtl_phase == "return" and math.dist(self.heli.xy, self.home_xy) < 0.5:
                self._rtl_phase = "land"
                self._start_descent()
        if self.mode in (LAND, RTL) and self.heli.alt_m <= 0.0 and self.heli.target_alt_m <= 0:
            if self.mode == LAND or self._rtl_phase == "land":
                self.armed = False
                self._event(events.LANDED)
