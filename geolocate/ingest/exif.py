"""Position of a photo from its EXIF GPS tags (Pillow), validated."""

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from PIL import Image

from geolocate.errors import RejectedItem

GPS_IFD = 0x8825
NULL_ISLAND_DEG = 1e-6  # (0, 0) is what broken GPS units write


@dataclass(frozen=True)
class Position:
    lat: float
    lon: float
    alt_m: float | None = None
    heading_deg: float | None = None


def _float(value: Any) -> float:
    number = float(value)  # IFDRational, int or float; a 0 denominator gives nan
    if not math.isfinite(number):
        raise ValueError(value)
    return number


def _dms(value: Any) -> float:
    if isinstance(value, tuple | list):
        degrees, minutes, seconds = (_float(v) for v in value)
        return degrees + minutes / 60 + seconds / 3600
    return _float(value)


def check_position(lat: float, lon: float, where: str) -> None:
    """Reject positions that are out of range or exactly (0, 0)."""
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        raise RejectedItem("bad-gps", f"{where}: position {lat}, {lon} is out of range")
    if abs(lat) < NULL_ISLAND_DEG and abs(lon) < NULL_ISLAND_DEG:
        raise RejectedItem("null-island", f"{where}: position is (0, 0), a missing GPS fix")


def gps_position(img: Image.Image, path: Path) -> Position:
    """The EXIF GPS position of an opened image; RejectedItem if absent or invalid."""
    gps = img.getexif().get_ifd(GPS_IFD)
    if 2 not in gps or 4 not in gps:
        raise RejectedItem("no-gps", f"{path}: no EXIF GPS position (give it in a manifest CSV)")
    try:
        lat = _dms(gps[2]) * (-1 if str(gps.get(1, "N")).upper().startswith("S") else 1)
        lon = _dms(gps[4]) * (-1 if str(gps.get(3, "E")).upper().startswith("W") else 1)
    except (ValueError, TypeError, ZeroDivisionError):
        raise RejectedItem("bad-gps", f"{path}: EXIF GPS position is malformed") from None
    check_position(lat, lon, str(path))
    alt = heading = None
    try:
        if 6 in gps:
            below = gps.get(5) in (1, b"\x01")
            alt = _float(gps[6]) * (-1 if below else 1)
        if 17 in gps:
            heading = _float(gps[17]) % 360.0
    except (ValueError, TypeError, ZeroDivisionError):
        pass  # altitude and heading are optional: drop malformed ones
    return Position(lat=lat, lon=lon, alt_m=alt, heading_deg=heading)


DRONE_MAKES = ("DJI", "PARROT", "AUTEL", "SKYDIO", "YUNEEC")
EXIF_MAKE = 0x010F


def from_drone(img: Image.Image) -> bool:
    """Whether the photo says it was taken from a drone: a drone maker in EXIF Make, or
    gimbal angles in its XMP (DJI's drone-dji:GimbalPitchDegree, Parrot's Camera:...)."""
    make = str(img.getexif().get(EXIF_MAKE, "")).strip("\x00 ").upper()
    if make.startswith(DRONE_MAKES):
        return True
    xmp = img.info.get("xmp")
    if isinstance(xmp, str):
        xmp = xmp.encode("utf-8", "replace")
    return isinstance(xmp, bytes) and b"Gimbal" in xmp
