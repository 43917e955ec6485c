"""Where the ground station tells the helicopter to fly: SET_POSITION_TARGET_LOCAL_NED,
MAV_CMD_DO_REPOSITION and the guided "fly to here" mission item, plus the (empty) mission.

Frames: LOCAL_NED is (x north, y east, z down) about the origin; the world frame is (x east,
y north). The BODY frames (MAVProxy's ``position``) are offsets from the helicopter rotated
by its heading, as ArduCopter. Geodetic targets are converted with the world's
:class:`~kestrel.geo.GeoOrigin`; AMSL altitudes are taken relative to home at the origin
altitude.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.vehicle import ACCEPTED, FAILED, GUIDED, UNSUPPORTED
from kestrel.mavlink.dialect import mavlink

_LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                 mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
_BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
_GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_POS_IGNORED, _VEL_IGNORED, _YAW_IGNORED = 0b111, 0b111000, 1024


class Guidance:
    """Guided targets for ``ctx.vehicle``; results and rejections counted in ``ctx.stats``
    (``setpoint_accepted`` / ``setpoint_rejected`` / ``setpoint_ignored`` /
    ``setpoint_bad_frame``)."""

    def __init__(self, ctx: HeliContext) -> None:
        self.ctx = ctx

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type → handler, for the vehicle's dispatch table."""
        return {"SET_POSITION_TARGET_LOCAL_NED": self.on_position_target,
                "MISSION_ITEM_INT": lambda m: self._mission_item(m, m.x / 1e7, m.y / 1e7),
                "MISSION_ITEM": lambda m: self._mission_item(m, float(m.x), float(m.y)),
                "MISSION_REQUEST_LIST": self._mission_request_list,
                "MISSION_COUNT": self._mission_count,
                "MISSION_CLEAR_ALL": self._mission_clear_all}

    def alt_above_home(self, frame: int, z: float) -> float:
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return z - self.ctx.origin.alt_m  # AMSL → above home (home at the origin altitude)
        return z

    # -- SET_POSITION_TARGET_LOCAL_NED -----------------------------------------------------
    def on_position_target(self, msg: Any) -> None:
        m, frame = msg.type_mask, msg.coordinate_frame
        if frame not in _LOCAL_FRAMES:
            self.ctx.stats["setpoint_bad_frame"] += 1
            return
        if (m & _POS_IGNORED) != _POS_IGNORED:
            result = self._position_target(msg, frame)
        elif (m & _VEL_IGNORED) != _VEL_IGNORED:
            n, e = self._to_ne(frame, 0.0 if m & 8 else msg.vx, 0.0 if m & 16 else msg.vy)
            result = self.ctx.vehicle.velocity(np.array([e, n]), self.ctx.clock.t_s)
        else:
            self.ctx.stats["setpoint_ignored"] += 1
            return
        if result == ACCEPTED and not (m & _YAW_IGNORED) and math.isfinite(msg.yaw):
            self.ctx.vehicle.heli.yaw = float(msg.yaw)
        self.ctx.stats["setpoint_accepted" if result == ACCEPTED else "setpoint_rejected"] += 1

    def _to_ne(self, frame: int, a: float, b: float) -> tuple[float, float]:
        """(north, east) of a frame's (x, y): body (forward, right) is rotated by yaw."""
        if frame not in _BODY_FRAMES:
            return a, b
        yaw = self.ctx.vehicle.heli.yaw
        c, s = math.cos(yaw), math.sin(yaw)
        return a * c - b * s, a * s + b * c

    def _position_target(self, msg: Any, frame: int) -> int:
        m, heli = msg.type_mask, self.ctx.vehicle.heli
        n, e = self._to_ne(frame, 0.0 if m & 1 else msg.x, 0.0 if m & 2 else msg.y)
        if frame != mavlink.MAV_FRAME_LOCAL_NED:  # offsets from here
            xy = heli.xy + np.array([e, n])
            alt = None if m & 4 else heli.alt_m - msg.z
        else:
            xy = np.array([heli.xy[0] if m & 2 else e, heli.xy[1] if m & 1 else n])
            alt = None if m & 4 else -msg.z
        return self.ctx.vehicle.goto(xy, alt)

    # -- MAV_CMD_DO_REPOSITION (COMMAND_INT) -----------------------------------------------
    def reposition(self, msg: Any) -> int:
        """Fly to (lat, lon, alt) in a global frame; with the change-mode flag a flying
        helicopter switches to GUIDED first; ``param1`` > 0 sets the speed (m/s)."""
        if msg.frame not in _GLOBAL_FRAMES:
            return UNSUPPORTED
        v, params = self.ctx.vehicle, self.ctx.params
        if v.mode != GUIDED:
            if not int(msg.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return FAILED
            if not v.flying:
                return FAILED
            v.set_mode(GUIDED)
        xy = None
        if msg.x != 0 or msg.y != 0:
            xy = np.array(self.ctx.origin.to_local(msg.x / 1e7, msg.y / 1e7))
        alt = None if not math.isfinite(msg.z) else self.alt_above_home(msg.frame, msg.z)
        result = v.goto(xy, alt)
        if result == ACCEPTED and msg.param1 > 0:
            params.set("WPNAV_SPEED", msg.param1 * 100.0)
            v.apply_params()
        return result

    # -- missions: only the guided "fly to here" item (current = 2) ------------------------
    def _mission_item(self, msg: Any, lat: float, lon: float) -> None:
        if msg.current == 2 and msg.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            xy = np.array(self.ctx.origin.to_local(lat, lon))
            alt = self.alt_above_home(msg.frame, float(msg.z))
            ok = self.ctx.vehicle.goto(xy, alt) == ACCEPTED
            res = mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_ERROR
        else:
            res = mavlink.MAV_MISSION_UNSUPPORTED
        self._mission_ack(msg, res)

    def _mission_request_list(self, msg: Any) -> None:
        self.ctx.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                        getattr(msg, "mission_type", 0))

    def _mission_count(self, msg: Any) -> None:
        self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED if msg.count == 0
                          else mavlink.MAV_MISSION_UNSUPPORTED)

    def _mission_clear_all(self, msg: Any) -> None:
        self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)

    def _mission_ack(self, msg: Any, result: int) -> None:
        self.ctx.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                      getattr(msg, "mission_type", 0))
