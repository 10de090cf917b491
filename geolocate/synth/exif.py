"""JPEG files with real EXIF GPS tags, written with Pillow (no extra dependency).

Degrees are stored as degrees, minutes and seconds with seconds in 1/10000 (3e-8 degrees),
so an EXIF reader recovers the position far better than 1e-6 degrees.
"""

import io
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import ExifTags, Image, TiffImagePlugin

GPS = ExifTags.GPS
SECOND_DENOMINATOR = 10_000
QUALITY = 92


def _dms(value: float) -> tuple[TiffImagePlugin.IFDRational, ...]:
    units = round(abs(value) * 3600 * SECOND_DENOMINATOR)  # in 1/10000 arc seconds
    deg, rest = divmod(units, 3600 * SECOND_DENOMINATOR)
    minutes, sec = divmod(rest, 60 * SECOND_DENOMINATOR)
    R = TiffImagePlugin.IFDRational
    return R(deg, 1), R(minutes, 1), R(sec, SECOND_DENOMINATOR)


def gps_exif(
    lat: float, lon: float, heading: float | None, focal_35mm: int | None = None
) -> Image.Exif:
    exif = Image.Exif()
    exif[ExifTags.Base.Make] = "geolocate"
    exif[ExifTags.Base.Model] = "synth city"
    if focal_35mm is not None:
        exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] = focal_35mm
    gps = exif.get_ifd(ExifTags.IFD.GPSInfo)
    gps[GPS.GPSVersionID] = b"\x02\x03\x00\x00"
    gps[GPS.GPSLatitudeRef] = "N" if lat >= 0 else "S"
    gps[GPS.GPSLatitude] = _dms(lat)
    gps[GPS.GPSLongitudeRef] = "E" if lon >= 0 else "W"
    gps[GPS.GPSLongitude] = _dms(lon)
    if heading is not None:
        gps[GPS.GPSImgDirectionRef] = "T"
        gps[GPS.GPSImgDirection] = TiffImagePlugin.IFDRational(round(heading % 360 * 100), 100)
    return exif


def jpeg_bytes(rgb: NDArray[np.uint8], exif: Image.Exif) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG", quality=QUALITY, exif=exif.tobytes())
    return buf.getvalue()


def write_jpeg(path: Path, rgb: NDArray[np.uint8], exif: Image.Exif) -> None:
    path.write_bytes(jpeg_bytes(rgb, exif))
