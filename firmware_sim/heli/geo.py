"""Local metric frame ↔ geodetic coordinates around a fixed origin (flat-earth tangent plane).

World frame: ``x`` east, ``y`` north, metres (trajectory CSV frame). MAVLink LOCAL_NED:
``x`` north, ``y`` east, ``z`` down, relative to the same origin (the EKF origin).

.. math:: \\varphi = \\varphi_0 + \\frac{y}{R}, \\qquad
          \\lambda = \\lambda_0 + \\frac{x}{R \\cos\\varphi_0}

(equirectangular approximation, R = 6 378 137 m; error < 0.1 % over the ~5 km scenarios).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_R_M = 6378137.0


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of the world frame: latitude/longitude in degrees, altitude (m AMSL)."""

    lat_deg: float = 42.3601
    lon_deg: float = -71.0589
    alt_m: float = 10.0

    def __post_init__(self) -> None:
        if not (-85.0 <= self.lat_deg <= 85.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"bad geodetic origin {self.lat_deg}, {self.lon_deg}")

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """``"LAT,LON[,ALT]"`` → origin (ValueError on bad text)."""
        parts = [float(p) for p in text.split(",")]
        if len(parts) not in (2, 3):
            raise ValueError(f"origin must be LAT,LON[,ALT], got {text!r}")
        return cls(*parts)

    def to_geo(self, x_east: float, y_north: float) -> tuple[float, float]:
        """World (x east, y north) metres → (lat, lon) degrees."""
        lat = self.lat_deg + math.degrees(y_north / EARTH_R_M)
        lon = self.lon_deg + math.degrees(
            x_east / (EARTH_R_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) degrees → world (x east, y north) metres."""
        y = math.radians(lat_deg - self.lat_deg) * EARTH_R_M
        x = (math.radians(lon_deg - self.lon_deg) * EARTH_R_M
             * math.cos(math.radians(self.lat_deg)))
        return x, y
