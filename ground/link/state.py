"""What the ground station knows of the vehicle, built only from the MAVLink it received.

Frames: MAVLink LOCAL_NED is (x north, y east, z down) about the EKF origin; the world frame
of the missions is (x east, y north) metres about the same origin
(:mod:`kestrel.geo`), so ``world = (local.y, local.x)``. Geodetic positions
(GLOBAL_POSITION_INT, ADSB_VEHICLE, CAMERA_TRACKING_GEO_STATUS) go back to the world frame
with :class:`~kestrel.geo.GeoOrigin` built from GPS_GLOBAL_ORIGIN.

:class:`StateReader` keeps a :class:`VehicleState` up to date from the vehicle's telemetry
(HEARTBEAT, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, BATTERY_STATUS, SYS_STATUS,
GPS_GLOBAL_ORIGIN), one handler per message type.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kestrel.geo import GeoOrigin
from kestrel.mavlink.dialect import mavlink, mavutil


def mode_name(vehicle_type: int, custom_mode: int) -> str:
    """The flight mode's name for a vehicle type (ArduPilot's names; ``Mode(n)`` if none)."""
    names = mavutil.mode_mapping_bynumber(vehicle_type) or {}
    return names.get(custom_mode, f"Mode({custom_mode})")


@dataclass
class TargetReport:
    """A target the vehicle reported (ADSB_VEHICLE, optionally CAMERA_TRACKING_GEO_STATUS).

    xy: world frame (x east, y north) m, or None until the geodetic origin is known;
    v_xy: world-frame velocity when the report carries one (alerts), else None;
    t_ms: simulated time (SYSTEM_TIME ``time_boot_ms``) of the world step it belongs to."""

    icao: int
    callsign: str
    lat_deg: float
    lon_deg: float
    xy: np.ndarray | None
    v_xy: np.ndarray | None
    t_ms: int | None
    alert: bool = False


@dataclass
class VehicleState:
    """The vehicle's last reported state. Times: ``*_wall`` are ``time.monotonic()`` of
    arrival; ``t_ms`` fields are the vehicle's simulated ``time_boot_ms``."""

    sysid: int | None = None
    compid: int | None = None
    vehicle_type: int | None = None
    autopilot: int | None = None
    custom_mode: int | None = None
    mode: str | None = None
    armed: bool | None = None
    system_status: int | None = None
    last_heartbeat_wall: float | None = None
    local_ned: tuple[float, float, float] | None = None       # x north, y east, z down (m)
    local_vel_ned: tuple[float, float, float] | None = None   # m/s
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    alt_rel_m: float | None = None
    heading_deg: float | None = None
    battery_remaining_pct: int | None = None
    battery_voltage_v: float | None = None
    battery_charge_state: int | None = None
    origin: GeoOrigin | None = None
    sim_time_ms: int | None = None
    #: latest report per callsign (``TGT01`` …), alert-network announcements included
    targets: dict[str, TargetReport] = field(default_factory=dict)
    statustexts: deque = field(default_factory=lambda: deque(maxlen=100))

    @property
    def heard(self) -> bool:
        return self.last_heartbeat_wall is not None

    @property
    def world_xy(self) -> np.ndarray | None:
        """Helicopter position in the world frame (x east, y north) from LOCAL_POSITION_NED."""
        if self.local_ned is None:
            return None
        return np.array([self.local_ned[1], self.local_ned[0]])

    def targets_at(self, t_ms: int | None) -> list[TargetReport]:
        """Targets reported at world step ``t_ms`` (the latest step when None)."""
        if t_ms is None:
            t_ms = self.sim_time_ms
        return [r for r in self.targets.values() if not r.alert and r.t_ms == t_ms]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (``ground status --json``)."""
        xy = self.world_xy
        tg = self.targets_at(None)
        return {
            "sysid": self.sysid, "mode": self.mode, "custom_mode": self.custom_mode,
            "armed": self.armed,
            "local_ned_m": None if self.local_ned is None else list(self.local_ned),
            "local_vel_ned_ms": None if self.local_vel_ned is None else list(self.local_vel_ned),
            "heading_deg": self.heading_deg,
            "world_xy_m": None if xy is None else [float(xy[0]), float(xy[1])],
            "lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_amsl_m": self.alt_amsl_m,
            "alt_rel_m": self.alt_rel_m,
            "battery_remaining_pct": self.battery_remaining_pct,
            "battery_voltage_v": self.battery_voltage_v,
            "battery_charge_state": self.battery_charge_state,
            "sim_time_s": None if self.sim_time_ms is None else self.sim_time_ms / 1000.0,
            "targets": [{"callsign": r.callsign, "icao": r.icao, "lat_deg": r.lat_deg,
                         "lon_deg": r.lon_deg, "xy_m": self._xy_of(r)} for r in tg],
            "last_statustext": self.statustexts[-1][1] if self.statustexts else None,
        }

    def _xy_of(self, r: TargetReport) -> list[float] | None:
        if r.xy is not None:
            return [float(r.xy[0]), float(r.xy[1])]
        if self.origin is None:
            return None
        x, y = self.origin.to_local(r.lat_deg, r.lon_deg)
        return [float(x), float(y)]

    def describe(self) -> str:
        """Human-readable multi-line summary (``ground status``)."""
        d = self.to_dict()

        def f(v: Any, fmt: str) -> str:
            return "?" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt % v

        lines = [f"vehicle {f(d['sysid'], '%d')}: mode {d['mode'] or '?'}, "
                 f"{'armed' if d['armed'] else 'disarmed' if d['armed'] is not None else '?'}"]
        if d["local_ned_m"] is not None:
            n, e, dn = d["local_ned_m"]
            lines.append(f"position local NED: N {n:.1f} m, E {e:.1f} m, D {dn:.1f} m")
        else:
            lines.append("position local NED: ?")
        lines.append(f"position geodetic: lat {f(d['lat_deg'], '%.7f')}, lon "
                     f"{f(d['lon_deg'], '%.7f')}, alt {f(d['alt_amsl_m'], '%.1f')} m AMSL "
                     f"({f(d['alt_rel_m'], '%.1f')} m above home)")
        lines.append(f"battery: {f(d['battery_remaining_pct'], '%d')}%, "
                     f"{f(d['battery_voltage_v'], '%.2f')} V")
        tg = d["targets"]
        if tg:
            desc = ", ".join(
                f"{t['callsign']}" + ("" if t["xy_m"] is None
                                      else f" ({t['xy_m'][0]:.0f}, {t['xy_m'][1]:.0f}) m")
                for t in tg)
            lines.append(f"targets in view: {len(tg)}: {desc}")
        else:
            lines.append("targets in view: 0")
        lines.append(f"last statustext: {d['last_statustext'] or '-'}")
        return "\n".join(lines)


class StateReader:
    """Telemetry handlers updating ``state`` (call them under the link's lock);
    ``positions`` holds the latest LOCAL_POSITION_NED samples as
    ``(time_boot_ms, world xy, world velocity)``."""

    def __init__(self, state: VehicleState, stats: Counter[str]) -> None:
        self.state = state
        self.stats = stats
        self.positions: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=256)

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type → handler, for the link's dispatch table."""
        return {"HEARTBEAT": self.on_heartbeat, "LOCAL_POSITION_NED": self._local_position,
                "GLOBAL_POSITION_INT": self._global_position,
                "BATTERY_STATUS": self._battery_status, "SYS_STATUS": self._sys_status,
                "GPS_GLOBAL_ORIGIN": self._gps_global_origin}

    def on_heartbeat(self, m: Any) -> None:
        st = self.state
        st.sysid, st.compid = m.get_srcSystem(), m.get_srcComponent()
        st.vehicle_type, st.autopilot = m.type, m.autopilot
        st.custom_mode = int(m.custom_mode)
        st.mode = mode_name(m.type, st.custom_mode)
        st.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        st.system_status = m.system_status
        st.last_heartbeat_wall = time.monotonic()

    def _local_position(self, m: Any) -> None:
        st = self.state
        st.local_ned = (m.x, m.y, m.z)
        st.local_vel_ned = (m.vx, m.vy, m.vz)
        self.positions.append((int(m.time_boot_ms), np.array([m.y, m.x]),
                               np.array([m.vy, m.vx])))

    def _global_position(self, m: Any) -> None:
        st = self.state
        st.lat_deg, st.lon_deg = m.lat / 1e7, m.lon / 1e7
        st.alt_amsl_m, st.alt_rel_m = m.alt / 1000.0, m.relative_alt / 1000.0
        st.heading_deg = None if m.hdg == 65535 else m.hdg / 100.0

    def _battery_status(self, m: Any) -> None:
        st = self.state
        st.battery_remaining_pct = None if m.battery_remaining < 0 else int(m.battery_remaining)
        cell0 = m.voltages[0]
        st.battery_voltage_v = None if cell0 == 65535 else cell0 / 1000.0
        st.battery_charge_state = getattr(m, "charge_state", None)

    def _sys_status(self, m: Any) -> None:
        st = self.state
        if st.battery_voltage_v is None and m.voltage_battery not in (0, 65535):
            st.battery_voltage_v = m.voltage_battery / 1000.0
        if st.battery_remaining_pct is None and m.battery_remaining >= 0:
            st.battery_remaining_pct = int(m.battery_remaining)

    def _gps_global_origin(self, m: Any) -> None:
        try:
            self.state.origin = GeoOrigin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        except ValueError:
            self.stats["bad_origin"] += 1
