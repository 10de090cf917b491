"""The feature store: immutable shard files of feature records under the data folder.

A shard holds the features of a batch of images, one ``.npy`` file of FEATURE_DTYPE records
(memory-mappable, no pickle). It is written to a temporary name, flushed to disk and renamed,
and only then does the catalogue commit the rows that point into it; its sha256 is
recorded so a damaged file is caught. A crash can leave an unreferenced shard behind,
never a referenced partial one; ``remove_orphans`` reclaims those.
"""

import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geolocate import npyfile
from geolocate.errors import GeolocateError
from geolocate.features.sift import FEATURE_DTYPE
from geolocate.hashing import sha256_hex

ORPHAN_AGE_S = 3600  # a shard younger than this may belong to a batch still committing


class CorruptShard(GeolocateError):
    """A shard file is missing, truncated or altered."""


@dataclass(frozen=True)
class WrittenShard:
    path: str  # relative to the data folder, as stored in feature_shards.path
    n_features: int
    n_bytes: int
    sha256: str


def shard_folder(data_dir: Path, collection_id: int) -> Path:
    return data_dir / "features" / f"collection-{collection_id}"


def write_shard(data_dir: Path, collection_id: int, features: np.ndarray) -> WrittenShard:
    """Durably write ``features`` (FEATURE_DTYPE) as a new shard and return its record."""
    if features.dtype != FEATURE_DTYPE:
        raise TypeError(f"expected FEATURE_DTYPE records, got {features.dtype}")
    folder = shard_folder(data_dir, collection_id)
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / f"{uuid.uuid4().hex}.npy"
    tmp = final.with_suffix(".npy.tmp")
    try:
        with open(tmp, "wb") as handle:
            npyfile.save(handle, features, tmp)
            handle.flush()
            os.fsync(handle.fileno())
    except OSError:
        tmp.unlink(missing_ok=True)  # a half-written shard is nobody's: leave none
        raise
    digest = sha256_hex(tmp)
    n_bytes = tmp.stat().st_size
    os.replace(tmp, final)
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the rename itself durable
    finally:
        os.close(dir_fd)
    return WrittenShard(
        path=str(final.relative_to(data_dir)),
        n_features=len(features),
        n_bytes=n_bytes,
        sha256=digest,
    )


def open_shard(data_dir: Path, rel_path: str, sha256: str | None = None) -> np.ndarray:
    """Memory-map a shard; with ``sha256``, verify its content first."""
    path = data_dir / rel_path
    if not path.is_file():
        raise CorruptShard(
            f"feature shard {path} is missing: run `geolocate features repair` on its "
            "collection, which re-extracts its images' features from their photos"
        )
    if sha256 is not None and sha256_hex(path) != sha256:
        raise CorruptShard(
            f"feature shard {path} does not match its checksum: it is damaged; run "
            "`geolocate features repair` on its collection, which re-extracts its images' "
            "features from their photos"
        )
    try:
        array: np.ndarray = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise CorruptShard(f"feature shard {path} cannot be read ({exc})") from None
    if array.dtype != FEATURE_DTYPE:
        raise CorruptShard(f"feature shard {path} holds {array.dtype}, not feature records")
    return array


def remove_orphans(
    data_dir: Path, collection_id: int, referenced: set[str], min_age_s: float = ORPHAN_AGE_S
) -> int:
    """Delete shard files (and temporaries) older than ``min_age_s`` that no row points to.

    Only a writer that knows no other writer is active may pass ``min_age_s=0``.
    """
    folder = shard_folder(data_dir, collection_id)
    if not folder.is_dir():
        return 0
    cutoff = time.time() - min_age_s
    removed = 0
    for path in folder.iterdir():
        rel = str(path.relative_to(data_dir))
        if rel in referenced or path.stat().st_mtime >= cutoff:
            continue
        if path.suffix == ".npy" or path.name.endswith(".npy.tmp"):
            path.unlink(missing_ok=True)
            removed += 1
    return removed
