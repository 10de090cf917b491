"""Small JPEGs of database photos, made once and kept in the data folder.

The photo is found by the image's id in the catalogue, never by a path from a request;
the thumbnail is written to a temporary name and renamed, so a reader never sees half
of one, and a photo gone from its source path is a 404 with the reason.
"""

import os
import tempfile
from pathlib import Path

from PIL import Image, ImageOps, UnidentifiedImageError
from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.catalogue.sql import one
from geolocate.serve.errors import ImageNotFound

SIDE = 320  # pixels on the long side: a map popup's photo
QUALITY = 80


def thumbnail(engine: Engine, data_dir: Path, collection: str, image_id: int) -> Path:
    """The cached thumbnail of image ``image_id`` of ``collection``, made on first use."""
    with engine.connect() as conn:
        col = collections.require(conn, collection)
        row = one(
            conn,
            "SELECT source_path FROM images WHERE id = %(i)s AND collection_id = %(c)s",
            {"i": image_id, "c": col.id},
        )
    if row is None:
        raise ImageNotFound(f"collection {collection!r} has no image {image_id}")
    target = data_dir / "thumbnails" / str(col.id) / f"{image_id}-{SIDE}.jpg"
    if target.is_file():
        return target
    source = Path(row.source_path)
    try:
        with Image.open(source) as img:
            small = ImageOps.exif_transpose(img)
            small.thumbnail((SIDE, SIDE))
            small = small.convert("RGB")
    except FileNotFoundError:
        raise ImageNotFound(
            f"image {image_id} of {collection!r}: its photo is no longer at the path it was "
            "ingested from"
        ) from None
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise ImageNotFound(
            f"image {image_id} of {collection!r}: photo unreadable ({exc})"
        ) from None
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".part")
    try:
        with os.fdopen(fd, "wb") as handle:
            small.save(handle, "JPEG", quality=QUALITY)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target
