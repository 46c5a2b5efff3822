"""Geodesy of the local frame: latitude/longitude/altitude <-> local NED about an origin (pure).

Like PX4's map projection, the local frame is an azimuthal equidistant projection on a sphere of
radius 6371 km about the origin (the `--home-lat/--home-lon/--home-alt` point, where the
simulator's ENU origin is). Over the few kilometres a quadcopter flies this is the flat-earth
map PX4 itself uses, and `to_local` inverts `to_global` to well below a millimetre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0


@dataclass(frozen=True)
class Origin:
    """The geodetic point at the local frame's origin (WGS84 degrees, metres above mean sea level)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"home latitude must be in (-90, 90) degrees, got {self.lat_deg}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] degrees, got {self.lon_deg}")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            raise ValueError(f"home altitude must be in [-500, 9000] m AMSL, got {self.alt_amsl_m}")


def to_global(origin: Origin, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED point."""
    lat0 = math.radians(origin.lat_deg)
    lon0 = math.radians(origin.lon_deg)
    x = north_m / EARTH_RADIUS_M
    y = east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        lat, lon = lat0, lon0
    else:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), _wrap_lon(math.degrees(lon)), origin.alt_amsl_m - down_m


def to_local(origin: Origin, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    """(north, east, down) in metres of a geodetic point."""
    lat0 = math.radians(origin.lat_deg)
    lon0 = math.radians(origin.lon_deg)
    lat = math.radians(lat_deg)
    dlon = math.radians(lon_deg) - lon0
    cos_dlon = math.cos(dlon)
    arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_dlon
    c = math.acos(max(-1.0, min(1.0, arg)))
    k = c / math.sin(c) if c > 1e-15 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_dlon) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(dlon) * EARTH_RADIUS_M
    return north, east, origin.alt_amsl_m - alt_amsl_m


def _wrap_lon(lon_deg: float) -> float:
    return (lon_deg + 180.0) % 360.0 - 180.0
