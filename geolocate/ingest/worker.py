"""Per-file work, run in pool processes: hash and read the position, then extract features.

Two steps so that files already in the catalogue (same content hash) cost a hash, not SIFT.
Functions here are top level and take/return plain data, so they cross process boundaries.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geolocate.errors import RejectedItem
from geolocate.features.image import DEFAULT_MAX_PIXELS, check_regular, load_gray, open_image
from geolocate.features.sift import extract
from geolocate.hashing import file_sha256
from geolocate.ingest.exif import Position, from_drone, gps_position
from geolocate.ingest.sources import Item


@dataclass(frozen=True)
class Scanned:
    """A readable photo with its content hash and position."""

    path: str
    sha256: bytes | None  # None: positions-only row whose file is not there (yet)
    position: Position
    width: int | None
    height: int | None
    drone: bool = False  # its EXIF says a drone took it (a hint: maybe not upright)


@dataclass(frozen=True)
class Extracted:
    scanned: Scanned
    features: np.ndarray  # FEATURE_DTYPE


@dataclass(frozen=True)
class Failed:
    path: str
    error: RejectedItem


@dataclass(frozen=True)
class ExtractOptions:
    max_side: int
    max_features: int
    max_pixels: int = DEFAULT_MAX_PIXELS


def scan_item(
    item: Item, max_pixels: int = DEFAULT_MAX_PIXELS, need_file: bool = True
) -> Scanned | Failed:
    """Hash the file and read its size and (unless the manifest gave one) GPS position."""
    path = Path(item.path)
    manifest_position = (
        Position(lat=item.lat, lon=item.lon, alt_m=item.alt_m, heading_deg=item.heading_deg)
        if item.lat is not None and item.lon is not None
        else None
    )
    try:
        if not _there(path):
            if manifest_position is not None and not need_file:
                return Scanned(item.path, None, manifest_position, None, None)
            raise RejectedItem("missing", f"{path}: file not found")
        check_regular(path)  # before hashing: a FIFO would block the open for ever
        try:
            digest = file_sha256(path).digest()
        except OSError as exc:
            raise RejectedItem(
                "unreadable", f"{path}: cannot read ({exc.strerror or exc})"
            ) from None
        with open_image(path, max_pixels) as img:
            swapped = img.getexif().get(0x0112, 1) in (5, 6, 7, 8)
            width, height = (img.height, img.width) if swapped else (img.width, img.height)
            position = manifest_position or gps_position(img, path)
            drone = from_drone(img)
        return Scanned(item.path, digest, position, width, height, drone)
    except RejectedItem as exc:
        return Failed(item.path, exc)


def _there(path: Path) -> bool:
    """Whether anything (a broken link too) is at ``path``; a name the OS refuses (a
    component over 255 bytes, a path past PATH_MAX) is this item's failure, not the run's."""
    try:
        path.lstat()
    except (FileNotFoundError, NotADirectoryError):
        return False
    except OSError as exc:
        raise RejectedItem("unreadable", f"{path}: cannot read ({exc.strerror or exc})") from None
    return True


def extract_item(scanned: Scanned, options: ExtractOptions) -> Extracted | Failed:
    """Decode completely and extract SIFT; RejectedItem reasons become Failed."""
    try:
        loaded = load_gray(Path(scanned.path), options.max_side, options.max_pixels)
        features = extract(loaded.gray, options.max_features)
        if len(features) == 0:
            raise RejectedItem("no-features", f"{scanned.path}: SIFT finds no features in it")
        return Extracted(scanned, features)
    except RejectedItem as exc:
        return Failed(scanned.path, exc)
