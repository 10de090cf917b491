"""One batch of photos made durable: features extracted in the pool, then the shard file
(fsync + rename) and one catalogue transaction with its rows — so a run killed at any moment
loses at most the batch in flight. Positions-only rows are one transaction per chunk."""

from collections.abc import Callable
from pathlib import Path

import numpy as np
from sqlalchemy import Connection, Engine

from geolocate.catalogue import locks
from geolocate.catalogue.locks import Lock
from geolocate.errors import RejectedItem
from geolocate.features.store import ORPHAN_AGE_S, remove_orphans, write_shard
from geolocate.ingest import catalogue
from geolocate.ingest.options import IngestOptions, IngestSummary
from geolocate.ingest.worker import Extracted, ExtractOptions, Failed, Scanned, extract_item
from geolocate.parallel import Pool


def register(
    engine: Engine, collection_id: int, scanned: list[Scanned], summary: IngestSummary
) -> None:
    with engine.begin() as conn:
        outcome = catalogue.register_positions(conn, collection_id, scanned)
    summary.ingested += len(outcome.stored)
    summary.present += len(outcome.present)
    summary.duplicates += outcome.duplicates


def extract(
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    scanned: list[Scanned],
    options: IngestOptions,
    summary: IngestSummary,
    pool: Pool,
    advance: Callable[[int], object],
    failures: list[tuple[str, RejectedItem]],
) -> None:
    with engine.begin() as conn:
        known = catalogue.existing_hashes(
            conn, collection_id, [s.sha256 for s in scanned if s.sha256]
        )
    unique: list[Scanned] = []
    first_of: dict[bytes, str] = {}
    for s in scanned:
        assert s.sha256 is not None  # scan_item(need_file=True) always hashes
        other = known.get(s.sha256) or first_of.get(s.sha256)
        if other is None:
            first_of[s.sha256] = s.path
            unique.append(s)
        elif other == s.path:
            summary.present += 1
        else:  # the same content under another name, stored or earlier in this run
            summary.duplicates.append((s.path, other))
    advance(len(scanned) - len(unique))

    extract_options = ExtractOptions(options.max_side, options.max_features, options.max_pixels)
    batch: list[Extracted] = []
    # In input order, so image ids (which break ties between equal scores) do not depend on
    # which worker finished first: two ingests of the same photos give the same catalogue.
    for result in pool.map(extract_item, unique, extract_options, ordered=True):
        advance(1)
        if isinstance(result, Failed):
            failures.append((result.path, result.error))
            continue
        batch.append(result)
        if len(batch) >= options.batch_size:
            commit(engine, data_dir, collection_id, batch, summary)
            batch = []
    if batch:
        commit(engine, data_dir, collection_id, batch, summary)


class ShardWriter:
    """Holds a shared advisory lock on a collection's shards while this run writes them.

    A writer that finds itself alone (the exclusive lock is free) first deletes every shard
    no row points to: what a killed run left between its rename and its commit. With
    other writers active only old orphans go (a young one may be about to commit).
    """

    def __init__(self, engine: Engine, data_dir: Path) -> None:
        self._engine = engine
        self._data_dir = data_dir
        self._conn: Connection | None = None
        self._collection = 0

    def __enter__(self) -> "ShardWriter":
        return self

    @property
    def opened(self) -> bool:
        return self._conn is not None

    def open(self, collection_id: int) -> None:
        if self._conn is not None:
            return
        self._collection = collection_id
        conn = self._engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        self._conn = conn
        alone = locks.try_lock(conn, Lock.SHARDS, collection_id)
        referenced = set(catalogue.shard_paths(conn, collection_id))
        remove_orphans(self._data_dir, collection_id, referenced, 0 if alone else ORPHAN_AGE_S)
        locks.lock(conn, Lock.SHARDS, collection_id, shared=True)
        if alone:
            locks.unlock(conn, Lock.SHARDS, collection_id)

    def __exit__(self, *exc: object) -> None:
        if self._conn is not None:
            locks.unlock(self._conn, Lock.SHARDS, self._collection, shared=True)
            self._conn.close()


def commit(
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    batch: list[Extracted],
    summary: IngestSummary,
) -> None:
    features = np.concatenate([e.features for e in batch])
    shard = write_shard(data_dir, collection_id, features)  # durable before the rows
    offsets = np.cumsum([0] + [len(e.features) for e in batch[:-1]])
    items = [(e.scanned, len(e.features), int(off)) for e, off in zip(batch, offsets, strict=True)]
    with engine.begin() as conn:
        outcome = catalogue.commit_features(conn, collection_id, shard, items)
    summary.ingested += len(outcome.stored)
    summary.present += len(outcome.present)
    summary.duplicates += outcome.duplicates
    stored = set(outcome.stored)
    summary.features += sum(len(e.features) for e in batch if e.scanned.path in stored)
