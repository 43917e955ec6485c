"""Local metric frame ↔ geodetic coordinates around a fixed origin (flat-earth tangent plane).

The one projection every kestrel program uses: the vehicle and the ground station convert
MAVLink's degrees with it, and the AIS loader turns vessel fixes into trajectory-CSV metres.

World frame: ``x`` east, ``y`` north, metres (trajectory CSV frame). MAVLink LOCAL_NED:
``x`` north, ``y`` east, ``z`` down, relative to the same origin (the EKF origin).

.. math:: \\varphi = \\varphi_0 + \\frac{y}{R}, \\qquad
          \\lambda = \\lambda_0 + \\frac{x}{R \\cos\\varphi_0}

(equirectangular approximation with the IUGG mean Earth radius R = 6 371 008.8 m; the error
against the ellipsoid is below 0.5 % over the few-kilometre areas kestrel works in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_R_M = 6_371_008.8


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

    @property
    def _east_m_per_rad(self) -> float:
        return EARTH_R_M * math.cos(math.radians(self.lat_deg))

    def to_geo(self, x_east: float, y_north: float) -> tuple[float, float]:
        """World (x east, y north) metres → (lat, lon) degrees."""
        lat = self.lat_deg + math.degrees(y_north / EARTH_R_M)
        lon = self.lon_deg + math.degrees(x_east / self._east_m_per_rad)
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) degrees → world (x east, y north) metres."""
        y = math.radians(lat_deg - self.lat_deg) * EARTH_R_M
        x = math.radians(lon_deg - self.lon_deg) * self._east_m_per_rad
        return x, y

    def to_xy(self, lon_deg: np.ndarray, lat_deg: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`to_local`: (N,) lon, lat degrees → (N, 2) metres east, north."""
        x = np.radians(np.asarray(lon_deg, dtype=float) - self.lon_deg) * self._east_m_per_rad
        y = np.radians(np.asarray(lat_deg, dtype=float) - self.lat_deg) * EARTH_R_M
        return np.column_stack([x, y])

    def to_lonlat(self, xy: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_xy`: (N, 2) metres → (N, 2) lon, lat degrees."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        lon = self.lon_deg + np.degrees(p[:, 0] / self._east_m_per_rad)
        lat = self.lat_deg + np.degrees(p[:, 1] / EARTH_R_M)
        return np.column_stack([lon, lat])
