"""The vehicle's telemetry: periodic streams at their rates, messages sent on request, and
the STATUSTEXT queue.

Streams (rates in Hz, wall clock, :data:`~firmware_sim.heli.config.DEFAULT_RATES_HZ`,
changeable with MAV_CMD_SET_MESSAGE_INTERVAL): HEARTBEAT, SYS_STATUS, GPS_RAW_INT,
BATTERY_STATUS, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, HOME_POSITION,
GPS_GLOBAL_ORIGIN (the geodetic origin of the world frame: world x east = LOCAL_NED y,
world y north = LOCAL_NED x; :class:`kestrel.geo.GeoOrigin` converts target lat/lon back).
SYSTEM_TIME marks each world step (:mod:`firmware_sim.heli.episodes`). ArduCopter
conventions (MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode numbers) so
MAVProxy and other ground stations name modes unmodified.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from firmware_sim.heli.battery import BatteryState
from firmware_sim.heli.config import DEFAULT_RATES_HZ
from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.failsafe import GcsFailsafe
from firmware_sim.heli.vehicle import ACCEPTED, DENIED, UNSUPPORTED
from kestrel.mavlink.dialect import mavlink

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
MAX_RATE_HZ = 50.0


def message_name(msgid: int) -> str | None:
    """The message type name of a MAVLink message id (None if unknown)."""
    cls = mavlink.mavlink_map.get(msgid)
    return None if cls is None else cls.msgname


class Telemetry:
    """Sends the telemetry of :class:`HeliContext` ``ctx``; ``rates_hz`` the current rate
    of each stream (0 = off)."""

    def __init__(self, ctx: HeliContext, rates_hz: Mapping[str, float], battery: BatteryState,
                 failsafe: GcsFailsafe) -> None:
        self.ctx = ctx
        self.battery = battery
        self.failsafe = failsafe
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        self.rates_hz.update(rates_hz)
        self._next_send: dict[str, float] = {}
        self._senders: dict[str, Callable[[], None]] = {
            "HEARTBEAT": self._heartbeat, "SYS_STATUS": self._sys_status,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "GLOBAL_POSITION_INT": self._global_position_int, "ATTITUDE": self._attitude,
            "VFR_HUD": self._vfr_hud, "GPS_RAW_INT": self._gps_raw_int,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin, "SYSTEM_TIME": self._system_time,
            "HOME_POSITION": self._home_position, "BATTERY_STATUS": self._battery_status,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }

    # -- scheduling ------------------------------------------------------------------------
    def send_periodic(self, now: float) -> None:
        """Queued texts, then every stream that is due at wall time ``now``."""
        self.flush_text()
        for name, hz in self.rates_hz.items():
            if hz <= 0:
                continue
            due = self._next_send.get(name, 0.0)
            if now >= due:
                self.send(name)
                self._next_send[name] = max(due + 1.0 / hz, now) if due else now + 1.0 / hz

    def set_interval(self, msgid: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: −1 off, 0 default rate, > 0 the interval (µs;
        at most :data:`MAX_RATE_HZ`). Returns the MAV_RESULT."""
        name = message_name(msgid)
        if name is None or name not in DEFAULT_RATES_HZ:
            return UNSUPPORTED
        if interval_us == -1:
            self.rates_hz[name] = 0.0
        elif interval_us == 0:
            self.rates_hz[name] = DEFAULT_RATES_HZ[name]
        elif interval_us > 0:
            self.rates_hz[name] = min(MAX_RATE_HZ, 1e6 / interval_us)
            self._next_send[name] = 0.0
        else:
            return DENIED
        return ACCEPTED

    def can_send(self, msgid: int) -> bool:
        """Whether MAV_CMD_REQUEST_MESSAGE for ``msgid`` can be served."""
        name = message_name(msgid)
        return name in DEFAULT_RATES_HZ or name == "AUTOPILOT_VERSION"

    def send_id(self, msgid: int) -> None:
        """Send message ``msgid`` once (one :meth:`can_send` accepts)."""
        name = message_name(msgid)
        if name is not None and self.can_send(msgid):
            self.send(name)

    def send(self, name: str) -> None:
        """Send message ``name`` now."""
        with self.ctx.lock:
            self._senders[name]()
        self.ctx.stats[f"tx_{name}"] += 1

    def flush_text(self) -> None:
        """Send the queued STATUSTEXT, then a new battery warning."""
        pending = self.ctx.texts.take()
        warning = self.battery.take_warning_text()
        if warning:
            pending.append((mavlink.MAV_SEVERITY_WARNING, warning[:50]))
        for sev, text in pending:
            self.ctx.mav.statustext_send(sev, text.encode())

    # -- messages --------------------------------------------------------------------------
    def _geo(self) -> tuple[float, float]:
        h = self.ctx.vehicle.heli
        return self.ctx.origin.to_geo(float(h.xy[0]), float(h.xy[1]))

    def _heartbeat(self) -> None:
        v = self.ctx.vehicle
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = (mavlink.MAV_STATE_CRITICAL if self.failsafe.stage
                 else mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY)
        self.ctx.mav.heartbeat_send(mavlink.MAV_TYPE_HELICOPTER,
                                    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, v.mode, state)

    def _sys_status(self) -> None:
        v, bat = self.ctx.vehicle, self.battery
        sensors = SENSORS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_GEOFENCE
        health = SENSORS
        if not bat.warning:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if v.inside_fence(v.heli.xy):
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE
        self.ctx.mav.sys_status_send(sensors, sensors, health, 100, int(bat.voltage * 1000), -1,
                                     bat.remaining, 0, 0, 0, 0, 0, 0)

    def _local_position_ned(self) -> None:
        h = self.ctx.vehicle.heli
        self.ctx.mav.local_position_ned_send(
            self.ctx.clock.time_boot_ms(), float(h.xy[1]), float(h.xy[0]), -h.alt_m,
            float(h.vel_xy[1]), float(h.vel_xy[0]), -h.vz_ms)

    def _global_position_int(self) -> None:
        h, o = self.ctx.vehicle.heli, self.ctx.origin
        lat, lon = self._geo()
        self.ctx.mav.global_position_int_send(
            self.ctx.clock.time_boot_ms(), int(lat * 1e7), int(lon * 1e7),
            int((o.alt_m + h.alt_m) * 1000), int(h.alt_m * 1000),
            int(h.vel_xy[1] * 100), int(h.vel_xy[0] * 100), int(-h.vz_ms * 100),
            int(math.degrees(h.yaw) % 360 * 100))

    def _attitude(self) -> None:
        h = self.ctx.vehicle.heli
        speed = float(np.hypot(*h.vel_xy))
        self.ctx.mav.attitude_send(self.ctx.clock.time_boot_ms(), 0.0, -min(0.35, 0.02 * speed),
                                   h.yaw, 0.0, 0.0, 0.0)

    def _vfr_hud(self) -> None:
        v = self.ctx.vehicle
        h = v.heli
        speed = float(np.hypot(*h.vel_xy))
        self.ctx.mav.vfr_hud_send(speed, speed, int(math.degrees(h.yaw) % 360),
                                  50 if v.armed else 0, float(self.ctx.origin.alt_m + h.alt_m),
                                  h.vz_ms)

    def _gps_raw_int(self) -> None:
        h = self.ctx.vehicle.heli
        lat, lon = self._geo()
        self.ctx.mav.gps_raw_int_send(int(self.ctx.clock.t_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                      int(lat * 1e7), int(lon * 1e7),
                                      int((self.ctx.origin.alt_m + h.alt_m) * 1000), 80, 120,
                                      int(np.hypot(*h.vel_xy) * 100), 65535, 14)

    def _gps_global_origin(self) -> None:
        o = self.ctx.origin
        self.ctx.mav.gps_global_origin_send(int(o.lat_deg * 1e7), int(o.lon_deg * 1e7),
                                            int(o.alt_m * 1000), self.ctx.clock.usec())

    def _system_time(self) -> None:
        self.ctx.mav.system_time_send(self.ctx.clock.usec(), self.ctx.clock.time_boot_ms())

    def _home_position(self) -> None:
        home, o = self.ctx.vehicle.home_xy, self.ctx.origin
        hl, ho = o.to_geo(float(home[0]), float(home[1]))
        self.ctx.mav.home_position_send(int(hl * 1e7), int(ho * 1e7), int(o.alt_m * 1000),
                                        float(home[1]), float(home[0]), 0.0,
                                        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                        int(self.ctx.clock.t_s * 1e6))

    def _battery_status(self) -> None:
        bat = self.battery
        mv = int(bat.voltage * 1000)
        cells = [min(mv, 65534)] + [65535] * 9
        rem = bat.remaining
        state = (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if rem < 10
                 else mavlink.MAV_BATTERY_CHARGE_STATE_LOW if rem < 25 or bat.warning
                 else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
        self.ctx.mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                         mavlink.MAV_BATTERY_TYPE_NIMH, 32767, cells, -1, -1, -1,
                                         rem, 0, state)

    def _autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        self.ctx.mav.autopilot_version_send(caps, 0x01000000, 0, 0, 0, [0] * 8, [0] * 8,
                                            [0] * 8, 0, 0, self.ctx.sysid)


