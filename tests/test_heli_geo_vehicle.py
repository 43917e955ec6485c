"""Geodetic conversion and the vehicle's mode logic without any link."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.heli.params import ParamStore, default_params
from firmware_sim.heli.vehicle import (
    ACCEPTED,
    DENIED,
    FAILED,
    GUIDED,
    LAND,
    RTL,
    UNSUPPORTED,
    Vehicle,
)
from kestrel.geo import GeoOrigin


def test_geo_roundtrip_and_scale():
    o = GeoOrigin(42.36, -71.06, 10.0)
    lat, lon = o.to_geo(1000.0, 2000.0)
    assert lat > o.lat_deg and lon > o.lon_deg
    assert o.to_local(lat, lon) == pytest.approx((1000.0, 2000.0), abs=1e-6)
    # one degree of latitude is R·π/180 on the mean-radius sphere (~111.2 km)
    assert o.to_local(o.lat_deg + 1.0, o.lon_deg)[1] == pytest.approx(111194.9, rel=1e-5)
    assert GeoOrigin.parse("1.5,2.5").alt_m == 10.0
    with pytest.raises(ValueError):
        GeoOrigin.parse("1")
    with pytest.raises(ValueError):
        GeoOrigin(95.0, 0.0)


def make_vehicle(airborne: bool = True) -> Vehicle:
    params = ParamStore(default_params(1000.0))
    return Vehicle(np.zeros(2), params, airborne=airborne, altitude_m=20.0,
                   fence=(-500.0, -500.0, 500.0, 500.0))


def fly(v: Vehicle, seconds: float, dt: float = 0.1) -> None:
    t = 0.0
    for _ in range(int(seconds / dt)):
        t += dt
        v.advance(dt, t)


def test_modes_and_results():
    v = make_vehicle()
    assert v.goto(np.array([10.0, 0.0])) == FAILED  # STABILIZE
    assert v.set_mode(5) == UNSUPPORTED and v.set_mode(77) == DENIED
    assert v.set_mode(GUIDED) == ACCEPTED
    assert v.goto(np.array([900.0, 0.0])) == DENIED  # outside the fence
    assert v.goto(np.array([100.0, 0.0]), 30.0) == ACCEPTED
    fly(v, 15.0)
    assert v.heli.xy == pytest.approx([100.0, 0.0]) and v.heli.alt_m == pytest.approx(30.0)
    assert v.arm(False) == DENIED  # flying
    assert v.set_mode(RTL) == ACCEPTED
    fly(v, 120.0)
    assert v.heli.xy == pytest.approx([0.0, 0.0], abs=1e-6)
    assert not v.armed and v.landed  # RTL lands and disarms at home


def test_takeoff_and_land():
    v = make_vehicle(airborne=False)
    assert v.takeoff(10.0) == FAILED  # not GUIDED, not armed
    v.set_mode(GUIDED)
    assert v.arm(True) == ACCEPTED
    assert v.takeoff(10.0) == ACCEPTED
    fly(v, 6.0)
    assert v.heli.alt_m == pytest.approx(10.0)
    assert v.set_mode(LAND) == ACCEPTED
    fly(v, 25.0)
    assert not v.armed
    assert v.arm(True) == FAILED  # LAND is not armable
