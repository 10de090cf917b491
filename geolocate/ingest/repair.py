"""Re-extract the features of images whose shard is missing or damaged.

A shard that fails its checksum cannot be fixed in place, and nothing else brings its
features back: `features extract` only handles images without features, a re-ingest finds
the photos "already present", and every index rebuild over them fails. Repair reads the
photos again (their content hash must still match) with the collection's recorded
feature parameters, writes new shards the usual way (temporary name, fsync, rename), and
repoints the image rows in one transaction per batch — image ids stay, so cells and
indexes keep referring to the same images. Once no row points to a damaged shard its row
and file go. Images whose photo is gone or changed lose their features (their rows, ids
and positions stay, as if registered with ``--positions-only``) and are reported: with the
photo restored, `geolocate features extract` gives them features again.
"""

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, text

from geolocate.catalogue import collections, locks
from geolocate.catalogue.locks import Lock
from geolocate.errors import NotReady, RejectedItem
from geolocate.features.image import DEFAULT_MAX_PIXELS, load_gray
from geolocate.features.sift import extract
from geolocate.features.store import CorruptShard, open_shard, write_shard
from geolocate.hashing import file_sha256, sha256_hex
from geolocate.ingest.catalogue import register_shard
from geolocate.parallel import Pool
from geolocate.progress import Event, Progress, silent
from geolocate.workspace import Workspace, writes

BATCH = 64  # images per new shard and transaction, as ingest's default --batch-size


TASK = "re-extracting"


@dataclass(frozen=True)
class Photo:
    """An image to re-extract: what its row says about it."""

    image_id: int
    path: str
    sha256: bytes | None
    max_side: int
    max_features: int
    max_pixels: int


@dataclass
class RepairReport:
    collection: str
    damaged: dict[str, str] = field(default_factory=dict)  # shard path -> what is wrong
    repaired: int = 0
    features: int = 0
    gone: list[tuple[str, str]] = field(default_factory=list)  # (photo, why) not repaired

    def as_dict(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "damaged_shards": self.damaged,
            "repaired_images": self.repaired,
            "features": self.features,
            "photos_gone": [{"path": p, "reason": r} for p, r in self.gone],
        }


def damaged_shards(conn: Connection, data_dir: Path, collection_id: int) -> dict[int, str]:
    """Shard id -> what is wrong, for every shard of the collection that fails its checks."""
    rows = conn.execute(
        text("SELECT id, path, sha256 FROM feature_shards WHERE collection_id = :c ORDER BY id"),
        {"c": collection_id},
    )
    found = {}
    for row in rows:
        path = data_dir / row.path
        if not path.is_file():
            found[int(row.id)] = "missing"
        elif sha256_hex(path) != row.sha256:
            found[int(row.id)] = "does not match its checksum"
        else:
            try:
                open_shard(data_dir, row.path)
            except CorruptShard:
                found[int(row.id)] = "unreadable"
    return found


def reextract(photo: Photo) -> tuple[int, np.ndarray | str]:
    """(image id, features) or (image id, why not) — runs in pool processes."""
    path = Path(photo.path)
    try:
        if not path.is_file():
            return photo.image_id, "missing"
        if photo.sha256 is not None and file_sha256(path).digest() != photo.sha256:
            return photo.image_id, "changed since it was ingested (other content hash)"
        loaded = load_gray(path, photo.max_side, photo.max_pixels)
        return photo.image_id, extract(loaded.gray, photo.max_features)
    except RejectedItem as exc:
        return photo.image_id, f"{exc.reason} ({exc})"
    except OSError as exc:
        return photo.image_id, f"unreadable ({exc.strerror or exc})"


@contextmanager
def _writing(engine: Engine, collection_id: int) -> Iterator[None]:
    """Count as a shard writer (ingest's shared lock): no lone ingest deletes new shards."""
    with engine.connect() as conn:
        lock = conn.execution_options(isolation_level="AUTOCOMMIT")
        locks.lock(lock, Lock.SHARDS, collection_id, shared=True)
        try:
            yield
        finally:
            locks.unlock(lock, Lock.SHARDS, collection_id, shared=True)


@writes
def repair(ws: Workspace, workers: int = 1, progress: Progress = silent) -> RepairReport:
    """Re-extract every image of damaged or missing shards; see the module docstring."""
    engine, data_dir, collection = ws.engine, ws.data_dir, ws.collection
    report = RepairReport(collection)
    with engine.connect() as conn:
        col = collections.require(conn, collection)
        params = col.feature_params
        damaged = damaged_shards(conn, data_dir, col.id)
        paths: dict[int, str] = dict(
            conn.execute(
                text("SELECT id, path FROM feature_shards WHERE id = ANY(:ids)"),
                {"ids": list(damaged)},
            ).all()
        )
        rows = conn.execute(
            text(
                "SELECT id, source_path, content_hash, width, height FROM images "
                "WHERE shard_id = ANY(:ids) ORDER BY id"
            ),
            {"ids": list(damaged)},
        ).all()
    report.damaged = {str(paths[i]): why for i, why in damaged.items()}
    if not damaged:
        return report
    if params is None:
        raise NotReady(f"collection {collection!r} has no recorded feature parameters")
    assert params is not None
    photos = [
        Photo(
            int(r.id),
            r.source_path,
            bytes(r.content_hash) if r.content_hash is not None else None,
            int(params["max_side"]),
            int(params["max_features"]),
            # the photo was accepted once: never refuse it now for its size
            max(DEFAULT_MAX_PIXELS, (r.width or 0) * (r.height or 0) + 1),
        )
        for r in rows
    ]
    progress(Event(TASK, total=len(photos)))
    by_id = {p.image_id: p.path for p in photos}
    with _writing(engine, col.id), Pool(workers) as pool:
        batch: list[tuple[int, np.ndarray]] = []
        lost: list[int] = []
        for image_id, result in pool.map(reextract, photos):
            progress(Event(TASK, advance=1))
            if isinstance(result, str):
                report.gone.append((by_id[image_id], result))
                lost.append(image_id)
                continue
            batch.append((image_id, result))
            if len(batch) >= BATCH:
                _commit(engine, data_dir, col.id, list(damaged), batch, report)
                batch = []
        if batch:
            _commit(engine, data_dir, col.id, list(damaged), batch, report)
        _detach(engine, list(damaged), lost)
        _drop_shards(engine, data_dir, list(damaged))
    return report


def _commit(
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    damaged: list[int],
    batch: list[tuple[int, np.ndarray]],
    report: RepairReport,
) -> None:
    """One new shard for the batch; its rows repointed in one transaction."""
    features = np.concatenate([f for _, f in batch])
    shard = write_shard(data_dir, collection_id, features)  # durable before the rows
    offsets = np.cumsum([0] + [len(f) for _, f in batch[:-1]])
    with engine.begin() as conn:
        shard_id = register_shard(conn, collection_id, shard)
        moved = conn.execute(
            text(
                "UPDATE images i SET shard_id = :s, shard_offset = u.off, n_features = u.n "
                "FROM unnest(CAST(:ids AS int[]), CAST(:offs AS bigint[]), CAST(:ns AS int[])) "
                "AS u(id, off, n) "
                # a concurrent repair may have moved them already: then this shard is unused
                "WHERE i.id = u.id AND i.shard_id = ANY(:damaged)"
            ),
            {
                "s": shard_id,
                "ids": [i for i, _ in batch],
                "offs": [int(o) for o in offsets],
                "ns": [len(f) for _, f in batch],
                "damaged": damaged,
            },
        ).rowcount
        if moved == 0:
            conn.execute(text("DELETE FROM feature_shards WHERE id = :s"), {"s": shard_id})
    if moved == 0:
        (data_dir / shard.path).unlink(missing_ok=True)
        return
    report.repaired += moved
    report.features += len(features)


def _detach(engine: Engine, damaged: list[int], image_ids: list[int]) -> None:
    """Images that could not be repaired keep their row, without features."""
    if not image_ids:
        return
    with engine.begin() as conn:
        conn.execute(
            text(
                "UPDATE images SET shard_id = NULL, shard_offset = NULL, n_features = NULL, "
                "status = 'registered' WHERE id = ANY(:ids) AND shard_id = ANY(:damaged)"
            ),
            {"ids": image_ids, "damaged": damaged},
        )


def _drop_shards(engine: Engine, data_dir: Path, damaged: list[int]) -> None:
    """Rows (then files) of damaged shards that no image points to any more."""
    with engine.begin() as conn:
        gone = (
            conn.execute(
                text(
                    "DELETE FROM feature_shards s WHERE s.id = ANY(:ids) AND NOT EXISTS "
                    "(SELECT 1 FROM images i WHERE i.shard_id = s.id) RETURNING path"
                ),
                {"ids": damaged},
            )
            .scalars()
            .all()
        )
    for rel in gone:
        (data_dir / rel).unlink(missing_ok=True)
