"""What the ground station knows of the vehicle, built only from the MAVLink it received.

Frames: MAVLink LOCAL_NED is (x north, y east, z down) about the EKF origin; the world frame
of the missions is (x east, y north) metres about the same origin
(:mod:`kestrel.geo`), so ``world = (local.y, local.x)``. Geodetic positions
(GLOBAL_POSITION_INT, ADSB_VEHICLE, CAMERA_TRACKING_GEO_STATUS) go back to the world frame
with :class:`~kestrel.geo.GeoOrigin` built from GPS_GLOBAL_ORIGIN.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kestrel.geo import GeoOrigin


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
    local_t_ms: int | None = None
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

    @property
    def local_xy(self) -> np.ndarray | None:
        """Alias of :attr:`world_xy`."""
        return self.world_xy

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
            "world_xy_m": None if xy is None else [float(xy[0]), float(xy[1])],
            "lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_amsl_m": self.alt_amsl_m,
            "alt_rel_m": self.alt_rel_m,
            "battery_remaining_pct": self.battery_remaining_pct,
            "battery_voltage_v": self.battery_voltage_v,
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
