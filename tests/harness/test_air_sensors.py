"""Barometer, magnetometer and GPS models (flypend.harness.nodes.air_sensors) against
known values."""

from __future__ import annotations

import math

import pytest

from flypend.harness.nodes.air_sensors import GeoOrigin, MagneticField, isa, pressure_altitude
from flypend.link.frames import euler_zyx_to_quat


def test_isa_known_values():
    assert isa(0.0) == pytest.approx((101_325.0, 288.15))
    p, t = isa(1000.0)  # ISO 2533 table: 89 874.6 Pa, 281.65 K
    assert p == pytest.approx(89_874.6, abs=2.0) and t == pytest.approx(281.65)
    assert isa(11_000.0)[0] == pytest.approx(22_632.1, rel=1e-3)
    for h in (-100.0, 488.0, 3000.0):
        assert pressure_altitude(isa(h)[0]) == pytest.approx(h, abs=1e-6)


def test_magnetic_field_in_the_body_frame():
    m = MagneticField()
    assert m.body((1, 0, 0, 0)) == pytest.approx((m.east_g, m.north_g, m.up_g))
    # nose north (yaw +90 deg about O's z): body x sees the north component
    b = m.body(euler_zyx_to_quat(0, 0, math.pi / 2))
    assert b == pytest.approx((m.north_g, -m.east_g, m.up_g))
    assert math.dist(b, (0, 0, 0)) == pytest.approx(math.dist(m.body((1, 0, 0, 0)), (0, 0, 0)))


def test_geodetic_from_local_position():
    o = GeoOrigin(lat_deg=0.0, lon_deg=0.0, alt_m=100.0)
    lat, lon, alt = o.geodetic((1000.0, 0.0, 5.0))  # 1 km east on the equator
    assert lat == 0.0 and alt == 105.0
    assert lon == pytest.approx(math.degrees(1000.0 / 6_378_137.0))
    lat, _, _ = o.geodetic((0.0, 1000.0, 0.0))  # meridian radius at the equator
    assert lat == pytest.approx(math.degrees(1000.0 / 6_335_439.3), rel=1e-6)
    z = GeoOrigin()
    assert z.geodetic((0, 0, 0)) == (z.lat_deg, z.lon_deg, z.alt_m)


def test_geo_origin_refuses_places_the_tangent_plane_and_isa_do_not_cover():
    for lat, lon, alt in [(31.5, 35.5, -430.0), (27.988, 86.925, 8849.0), (0.0, -180.0, 0.0)]:
        GeoOrigin(lat, lon, alt)  # the Dead Sea, Everest, the antimeridian
    for lat, lon, alt, why in [
        (90.0, 0.0, 0.0, "latitude"),  # no east at a pole: geodetic() divides by cos(lat)
        (-90.0, 0.0, 0.0, "latitude"),
        (math.nan, 0.0, 0.0, "latitude"),
        (0.0, 180.5, 0.0, "longitude"),
        (0.0, math.inf, 0.0, "longitude"),
        (0.0, 0.0, -2000.5, "altitude"),
        (0.0, 0.0, 11000.5, "altitude"),  # above the troposphere isa() models
        (0.0, 0.0, math.nan, "altitude"),
    ]:
        with pytest.raises(ValueError, match=why):
            GeoOrigin(lat, lon, alt)
