"""Local metric plane <-> WGS84 around an origin, and validation of region arguments.

The synthetic world is defined in metres on a plane (x east, y north); WGS84 positions are
derived from it by an equirectangular projection about the origin. The plane is the ground
truth, so the projection only has to be a fixed, invertible map, not a geodetic one.
"""

import math

import numpy as np
from numpy.typing import NDArray

from geolocate.errors import ConfigError, InvalidOption

EARTH_RADIUS_M = 6_371_008.8
MAX_ABS_LAT = 80.0  # beyond this the plane's metres stretch too much in longitude


def parse_origin(text: str) -> tuple[float, float]:
    """Parse ``LAT,LON`` in degrees, refusing anything off the globe."""
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise InvalidOption(
            "origin", text, "must be LAT,LON in degrees, e.g. 55.70,13.19"
        ) from None
    check_origin(lat, lon)
    return lat, lon


def check_origin(lat: float, lon: float) -> None:
    if not (math.isfinite(lat) and abs(lat) <= MAX_ABS_LAT):
        raise ConfigError(
            f"origin latitude {lat} is out of range: use -{MAX_ABS_LAT}..{MAX_ABS_LAT}"
        )
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ConfigError(f"origin longitude {lon} is out of range: use -180..180")


def check_extent(extent_km: float, lat: float) -> None:
    if not (math.isfinite(extent_km) and extent_km > 0):
        raise InvalidOption("extent_km", extent_km, "must be a positive number of kilometres")
    half_deg = math.degrees(extent_km * 500.0 / EARTH_RADIUS_M)
    if abs(lat) + half_deg > MAX_ABS_LAT + 5:
        raise InvalidOption(
            "extent_km",
            extent_km,
            f"reaches too close to a pole around latitude {lat}: "
            "use a smaller region or an origin nearer the equator",
        )


def to_latlon(
    lat0: float, lon0: float, x: NDArray[np.float64], y: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Plane metres (east, north) to degrees; longitudes wrap into [-180, 180)."""
    lat = lat0 + np.degrees(y / EARTH_RADIUS_M)
    lon = lon0 + np.degrees(x / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, (lon + 180.0) % 360.0 - 180.0
