"""Decode a photo for feature extraction, the same way for database and query images.

Pillow decodes the whole file (``cv2.imread`` silently accepts truncated JPEGs), applies the
EXIF orientation, and downsamples during JPEG decoding where it can (``draft``), which
makes large photos cheap to read.
"""

import stat
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from geolocate.errors import RejectedItem

DEFAULT_MAX_SIDE = 1024
DEFAULT_MAX_PIXELS = 120_000_000  # a 12k x 10k photo; larger is treated as a decompression bomb


@dataclass(frozen=True)
class LoadedImage:
    gray: np.ndarray  # uint8, H x W, at most max_side on its long side
    width: int  # the photo's size after EXIF orientation, before downscaling
    height: int


_KINDS = {
    stat.S_IFDIR: "a folder",
    stat.S_IFIFO: "a named pipe (FIFO)",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
}


def check_regular(path: Path) -> None:
    """RejectedItem unless ``path`` is a regular file (after links): opening a FIFO named
    ``x.jpg`` would block for ever, and a folder or device is no photo either."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        if path.is_symlink():  # a link whose target is gone: it is there, but unreadable
            raise RejectedItem("unreadable", f"{path}: a link to a missing file") from None
        raise RejectedItem("missing", f"{path}: no such file") from None
    except OSError as exc:
        raise RejectedItem("unreadable", f"{path}: cannot read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        kind = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
        raise RejectedItem("not-a-file", f"{path}: is {kind}, not a photo file")


def open_image(path: Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> Image.Image:
    """Open (not decode) a photo, rejecting non-files, empty, non-image and oversized ones."""
    check_regular(path)
    try:
        if path.stat().st_size == 0:
            raise RejectedItem("empty", f"{path}: empty file")
        Image.MAX_IMAGE_PIXELS = None  # our own limit below, with a clearer message
        img = Image.open(path)
    except RejectedItem:
        raise
    except UnidentifiedImageError:
        raise RejectedItem("not-an-image", f"{path}: not an image Pillow can read") from None
    except OSError as exc:
        raise RejectedItem("unreadable", f"{path}: cannot read ({exc.strerror or exc})") from None
    w, h = img.size
    if w * h > max_pixels:
        img.close()
        raise RejectedItem(
            "too-large",
            # No flag named here: ingest can raise the limit (its CLI says how), query cannot.
            f"{path}: {w}x{h} = {w * h / 1e6:.0f} MP exceeds the {max_pixels / 1e6:.0f} MP limit "
            "on decoded pixels (a guard against decompression bombs)",
        )
    return img


def load_gray(
    path: Path, max_side: int = DEFAULT_MAX_SIDE, max_pixels: int = DEFAULT_MAX_PIXELS
) -> LoadedImage:
    """Decode completely, orient by EXIF, convert to grayscale, downscale to ``max_side``."""
    with open_image(path, max_pixels) as img:
        orientation = img.getexif().get(0x0112, 1)
        swapped = orientation in (5, 6, 7, 8)
        w, h = (img.height, img.width) if swapped else (img.width, img.height)
        scale = min(1.0, max_side / max(w, h))
        if img.format == "JPEG":
            # Decode straight to gray, downscaled in the DCT domain by a power of two (never
            # below the target size): much cheaper than decoding colour at full size.
            img.draft("L", (round(img.width * scale), round(img.height * scale)))
        try:
            img.load()
        except OSError as exc:
            reason = "truncated" if "truncated" in str(exc) else "corrupt"
            raise RejectedItem(reason, f"{path}: image data is {reason} ({exc})") from None
        except (ValueError, SyntaxError) as exc:
            raise RejectedItem("corrupt", f"{path}: image data is corrupt ({exc})") from None
        if orientation != 1:
            img = ImageOps.exif_transpose(img)
        gray = np.asarray(img if img.mode == "L" else img.convert("L"))
    long_side = max(gray.shape)
    if long_side > max_side:
        f = max_side / long_side
        size = (max(1, round(gray.shape[1] * f)), max(1, round(gray.shape[0] * f)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return LoadedImage(gray=np.ascontiguousarray(gray), width=w, height=h)
