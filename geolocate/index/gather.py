"""Read the features of a set of images from the feature store, shard by shard."""

from pathlib import Path

import numpy as np
from sqlalchemy import Connection, text

from geolocate.features.store import open_shard
from geolocate.index.rows import ROW_DTYPE


def gather(conn: Connection, data_dir: Path, image_ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Descriptors (n, 128) uint8 and their rows (image id, keypoint) for ``image_ids``.

    Rows come in (image id, feature) order, so a rebuild over the same members gives the
    same matrix. Each shard is verified against its checksum once.
    """
    rows = conn.execute(
        text(
            "SELECT i.id, i.n_features, i.shard_offset, s.path, s.sha256 "
            "FROM images i JOIN feature_shards s ON s.id = i.shard_id "
            "WHERE i.id = ANY(:ids) AND i.n_features > 0 ORDER BY i.id"
        ),
        {"ids": list(image_ids)},
    ).all()
    total = sum(r.n_features for r in rows)
    desc = np.empty((total, 128), dtype=np.uint8)
    table = np.empty(total, dtype=ROW_DTYPE)
    shards: dict[str, np.ndarray] = {}
    at = 0
    for r in rows:
        if r.path not in shards:
            shards[r.path] = open_shard(data_dir, r.path, r.sha256)
        part = shards[r.path][r.shard_offset : r.shard_offset + r.n_features]
        n = len(part)
        desc[at : at + n] = part["desc"]
        table["image_id"][at : at + n] = r.id
        for name in ("x", "y", "angle"):
            table[name][at : at + n] = part[name]
        at += n
    return desc[:at], table[:at]
