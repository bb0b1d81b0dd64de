"""Sensor models an autopilot needs beyond the IMU: barometer, magnetometer, GPS.

All in the project's frames (O = ENU, z up; body FLU), SI units; the autopilot
protocols in :mod:`flypend.link` turn them into their wire frames and units. No FMU
here: each model maps the plant's state to a reading.

- :func:`isa` - the International Standard Atmosphere's troposphere (ISO 2533):
  ``T = T0 - L h``, ``p = p0 (T / T0)^(g0 M / (R L))``.
- :class:`MagneticField` - a fixed Earth field in O, seen in the body frame.
- :class:`GeoOrigin` - latitude, longitude and altitude of O's origin; a position in
  O becomes WGS-84 coordinates on the local tangent plane (adequate for the metres
  the vehicle flies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flypend.link.frames import quat_to_matrix

__all__ = ["GeoOrigin", "MagneticField", "SensorNoise", "isa", "pressure_altitude"]

# ISO 2533 sea-level constants
_P0 = 101_325.0  # Pa
_T0 = 288.15  # K
_LAPSE = 0.0065  # K/m
_G0 = 9.80665  # m/s^2
_R = 8.314_462_618  # J/(mol K)
_M = 0.028_964_4  # kg/mol, dry air
_EXP = _G0 * _M / (_R * _LAPSE)  # 5.2559
# WGS-84
_A = 6_378_137.0  # m, equatorial radius
_E2 = 6.694_379_990_14e-3  # first eccentricity squared


def isa(alt_m: float) -> tuple[float, float]:
    """ISA troposphere at ``alt_m`` [m] AMSL (below 11 km): ``(pressure [Pa],
    temperature [K])``."""
    t = _T0 - _LAPSE * alt_m
    return _P0 * (t / _T0) ** _EXP, t


def pressure_altitude(p_pa: float) -> float:
    """The ISA altitude [m] of a static pressure [Pa] (inverse of :func:`isa`)."""
    return _T0 / _LAPSE * (1.0 - (p_pa / _P0) ** (1.0 / _EXP))


@dataclass(frozen=True)
class MagneticField:
    """A fixed Earth magnetic field.

    Attributes
    ----------
    east_g, north_g, up_g : float
        Field components in O (ENU) [gauss]. Default: about Zurich, where PX4's
        simulators start (assumed: 0.21 G horizontal to the north, 0.43 G down,
        declination 2 deg east).
    """

    east_g: float = 0.0075
    north_g: float = 0.2149
    up_g: float = -0.4296

    def body(self, quat_o_flu: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """The field [gauss] in body FLU for attitude ``quat_o_flu`` (body -> O)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = quat_to_matrix(quat_o_flu)
        b0, b1, b2 = self.east_g, self.north_g, self.up_g
        # R^T b, each component the sum of the same three products in the same order
        return (
            sum((r00 * b0, r10 * b1, r20 * b2)),
            sum((r01 * b0, r11 * b1, r21 * b2)),
            sum((r02 * b0, r12 * b1, r22 * b2)),
        )


@dataclass(frozen=True)
class GeoOrigin:
    """Where O's origin is on Earth.

    Attributes
    ----------
    lat_deg, lon_deg : float
        WGS-84 latitude in (-90, 90) (the tangent plane has no east at a pole) and
        longitude in [-180, 180] [deg]. Default: PX4's simulator home in Zurich
        (assumed).
    alt_m : float
        Altitude AMSL [m] of O's z = 0, in [-2000, 11000]: the troposphere of ISO
        2533, the layer :func:`isa` models (its tables start at -2 km; every place on
        the ground is inside). Default 488 (assumed, PX4's default home).
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        lat, lon, alt = self.lat_deg, self.lon_deg, self.alt_m
        if not -90.0 < lat < 90.0:  # NaN fails too
            raise ValueError(f"latitude must be in (-90, 90) deg, got {lat}")
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"longitude must be in [-180, 180] deg, got {lon}")
        if not -2000.0 <= alt <= 11000.0:
            raise ValueError(
                f"altitude must be in [-2000, 11000] m AMSL (ISA troposphere), got {alt}"
            )
        object.__setattr__(self, "_plane", self._tangent_plane())  # (geodetic's, once)

    def geodetic(self, pos_o: tuple[float, float, float]) -> tuple[float, float, float]:
        """``(lat [deg], lon [deg], alt [m] AMSL)`` of a position [m] in O (ENU), on
        the tangent plane at the origin (WGS-84 meridian and prime-vertical radii)."""
        lat0, lon0, r_n, r_e_cos, alt0 = self._plane
        lat = lat0 + math.degrees(pos_o[1] / r_n)
        lon = lon0 + math.degrees(pos_o[0] / r_e_cos)
        return lat, lon, alt0 + pos_o[2]

    def plane(self) -> tuple[float, float, float, float, float]:
        """The constants of :meth:`geodetic`: ``(lat [deg], lon [deg], meridian radius
        [m], prime-vertical radius times cos(lat) [m], alt [m])`` of the origin."""
        return self._plane

    def _tangent_plane(self) -> tuple[float, float, float, float, float]:
        phi = math.radians(self.lat_deg)
        s2 = 1.0 - _E2 * math.sin(phi) ** 2
        r_n = _A * (1.0 - _E2) / s2**1.5  # meridian radius of curvature
        r_e = _A / math.sqrt(s2)  # prime vertical radius of curvature
        return self.lat_deg, self.lon_deg, r_n, r_e * math.cos(phi), self.alt_m


@dataclass(frozen=True)
class SensorNoise:
    """White noise on the autopilot's sensors (standard deviations per sample).

    An autopilot takes a sensor whose value never changes for a stuck one (PX4's
    data validator after a run of equal samples), so a simulated vehicle at rest
    needs some noise. Values: assumed, of the order of Gazebo's default IMU, mag and
    baro models.

    Attributes
    ----------
    accel_mps2, gyro_rad_s, mag_gauss, baro_pa : float
    """

    accel_mps2: float = 0.02
    gyro_rad_s: float = 0.002
    mag_gauss: float = 0.001
    baro_pa: float = 1.0
