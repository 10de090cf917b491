"""Ingest orchestration: scan → skip known → extract in a process pool → commit in batches.

Each batch is made durable in two steps — the shard file (fsync + rename), then one
catalogue transaction with its rows — so a run killed at any moment loses at most the batch
in flight, and a re-run skips everything committed (by content hash).
"""

import functools
import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import (
    Future,
    ThreadPoolExecutor,
)
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import Connection, Engine

from geolocate.catalogue import collections, locks
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.locks import Lock
from geolocate.errors import RejectedItem
from geolocate.features.image import DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE
from geolocate.features.sift import DEFAULT_MAX_FEATURES
from geolocate.features.store import ORPHAN_AGE_S, remove_orphans, write_shard
from geolocate.ingest import bulk, catalogue
from geolocate.ingest.sources import (
    IMAGE_SUFFIXES,
    BadRow,
    Item,
    Tally,
    check_sources,
    count_rows,
    scan,
)
from geolocate.ingest.worker import (
    Extracted,
    ExtractOptions,
    Failed,
    Scanned,
    extract_item,
    scan_item,
)
from geolocate.parallel import Pool, workers_or_all
from geolocate.progress import Event, Progress, silent
from geolocate.workspace import Workspace

T = TypeVar("T")
R = TypeVar("R")

EXIT_SOME_FAILED = 3  # documented: some items failed, the rest were ingested
EXTRACT_CHUNK = 512  # photos scanned ahead of extraction
POSITIONS_CHUNK = 100_000  # rows per staging COPY and transaction (positions of folders)


@dataclass(frozen=True)
class IngestOptions:
    srid: int | None = None
    positions_only: bool = False
    workers: int = 0  # 0: all cores
    max_side: int = DEFAULT_MAX_SIDE
    max_features: int = DEFAULT_MAX_FEATURES
    max_pixels: int = DEFAULT_MAX_PIXELS
    batch_size: int = 64
    allow_outside: bool = False
    # Manifests with a role column: only the rows of this role; None: db; "all": every row.
    role: str | None = None
    retry_failed: bool = True  # photos whose failure is stored are tried again
    # The collection's photos are upright (the rotation filter); None: leave it as it is
    # (true for a new collection).
    upright: bool | None = None


@dataclass
class IngestSummary:
    collection: str
    ingested: int = 0
    present: int = 0
    duplicates: list[tuple[str, str]] = field(default_factory=list)
    failures: list[tuple[str, RejectedItem]] = field(default_factory=list)
    features: int = 0
    failed_before: int = 0  # photos skipped because they failed before (retry_failed off)
    role: str | None = None  # the manifest role taken (None: no manifest was filtered)
    skipped_by_role: dict[str, int] = field(default_factory=dict)  # rows of other roles
    drone_photos: int = 0  # photos read whose EXIF says a drone took them
    upright: bool | None = None  # the collection's setting after the run (None: no collection)

    @property
    def suggest_not_upright(self) -> bool:
        """Drone photos in a collection set upright: they may look straight down."""
        return bool(self.upright and self.drone_photos)

    @property
    def skipped_rows(self) -> int:
        return sum(self.skipped_by_role.values())

    @property
    def failed_by_reason(self) -> dict[str, int]:
        return dict(sorted(Counter(e.reason for _, e in self.failures).items()))

    @property
    def exit_code(self) -> int:
        return EXIT_SOME_FAILED if self.failures else 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "ingested": self.ingested,
            "already_present": self.present,
            "duplicates": [{"path": p, "same_as": o} for p, o in self.duplicates],
            "failed": len(self.failures),
            "failed_by_reason": self.failed_by_reason,
            "failures": [
                {"path": p, "reason": e.reason, "detail": str(e)} for p, e in self.failures
            ],
            "features": self.features,
            "failed_before": self.failed_before,
            "role": self.role,
            "skipped_rows": self.skipped_rows,
            "skipped_by_role": self.skipped_by_role,
            "drone_photos": self.drone_photos,
            "upright": self.upright,
        }

    def __repr__(self) -> str:
        failed = f", {len(self.failures)} failed" if self.failures else ""
        skipped = f", {self.skipped_rows} rows of other roles skipped" if self.skipped_rows else ""
        return (
            f"<IngestSummary {self.collection!r}: {self.ingested} ingested, {self.present} "
            f"already present{failed}{skipped}, {self.features:,} features>"
        )


def ingest(
    ws: Workspace, sources: list[Path], options: IngestOptions, progress: Progress = silent
) -> IngestSummary:
    """Ingest photos from folders and manifests into the workspace's collection.

    Positions only, a manifest is registered in bulk (ingest.bulk); folders and photos go
    through the per-photo pipeline. A manifest with a role column gives its
    ``options.role`` rows (default ``db``); the summary counts the rows left out by role.
    """
    tally = Tally()
    if not options.positions_only:
        entries = scan(sources, allow_outside=options.allow_outside, role=options.role, tally=tally)
        summary = _run(ws, entries, count_entries(sources, options.role), options, progress)
        summary.role, summary.skipped_by_role = tally.role, dict(sorted(tally.skipped.items()))
        return _settle_upright(ws, options, summary)
    check_sources(sources)
    manifests = [s for s in sources if s.is_file() and s.suffix.lower() == ".csv"]
    others = [s for s in sources if s not in manifests]
    summary = IngestSummary(ws.collection)
    if others:
        entries = scan(others, allow_outside=options.allow_outside, role=options.role)
        summary = _run(ws, entries, count_entries(others, options.role), options, progress)
    for manifest in manifests:
        progress(Event("registering", total=count_entries([manifest], options.role)))
        got = bulk.register_manifest(
            ws.engine,
            manifest,
            ws.collection,
            srid=options.srid,
            allow_outside=options.allow_outside,
            role=options.role,
            max_pixels=options.max_pixels,
            advance=lambda n: progress(Event("registering", advance=n)),
            tally=tally,
        )
        summary.ingested += got.ingested
        summary.present += got.present
        summary.duplicates += got.duplicates
        summary.failures += got.failures
    summary.role, summary.skipped_by_role = tally.role, dict(sorted(tally.skipped.items()))
    return _settle_upright(ws, options, summary)


def _settle_upright(ws: Workspace, options: IngestOptions, summary: IngestSummary) -> IngestSummary:
    """Apply ``options.upright`` to the collection; the summary records its setting."""
    with ws.engine.begin() as conn:
        col = collections.find(conn, ws.collection)
        if col is not None and options.upright is not None and options.upright != col.upright:
            col = collections.set_upright(conn, col, options.upright)
    summary.upright = None if col is None else col.upright
    return summary


def extract_pending(
    ws: Workspace, options: IngestOptions, progress: Progress = silent
) -> IngestSummary:
    """Extract features for every image of the collection registered without them."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        items = catalogue.pending_items(conn, col.id)
    return _run(ws, items, len(items), options, progress)


def _run(
    ws: Workspace,
    entries: Iterable[Item | BadRow],
    total: int,
    options: IngestOptions,
    progress: Progress,
) -> IngestSummary:
    """Stream the entries in chunks: scan, create the collection on first sight, store."""
    engine, data_dir = ws.engine, ws.data_dir
    summary = IngestSummary(ws.collection)
    task = "registering" if options.positions_only else "ingesting"
    chunk_size = POSITIONS_CHUNK if options.positions_only else EXTRACT_CHUNK
    col = ws.find()
    # Positions only: the catalogue stores chunk k while this thread parses chunk k+1.
    registering: Future[None] | None = None
    progress(Event(task, total=total))

    def advance(n: int) -> None:
        progress(Event(task, advance=n))

    with (
        Pool(workers_or_all(options.workers)) as pool,
        _ShardWriter(engine, data_dir) as writer,
        ThreadPoolExecutor(1) as background,
    ):
        for chunk in _chunks(entries, chunk_size):
            failures: list[tuple[str, RejectedItem]] = []
            items = []
            for entry in chunk:
                if isinstance(entry, BadRow):
                    failures.append((entry.path, entry.error))
                else:
                    items.append(entry)
            if col is not None and not options.positions_only:
                items = _not_done(engine, col, items, options, summary)
            scanned = []
            # Positions only: mostly a stat per row, cheaper inline than through a pool. In
            # input order: of two photos with the same content, the first listed is stored.
            results = (
                (scan_item(item, options.max_pixels, False) for item in items)
                if options.positions_only
                else pool.map(scan_item, items, options.max_pixels, True, ordered=True)
            )
            for result in results:
                if isinstance(result, Failed):
                    failures.append((result.path, result.error))
                else:
                    scanned.append(result)
                    summary.drone_photos += result.drone
            advance(len(chunk) - len(scanned))
            if col is None and scanned:
                with engine.begin() as conn:
                    col, _ = collections.get_or_create(
                        conn,
                        ws.collection,
                        options.srid,
                        [(s.position.lon, s.position.lat) for s in scanned],
                    )
            if col is not None:
                if options.positions_only:
                    if registering is not None:
                        registering.result()
                    registering = background.submit(_register, engine, col.id, scanned, summary)
                    registering.add_done_callback(
                        functools.partial(_advance_when_done, advance, len(scanned))
                    )
                else:
                    if not writer.opened:
                        with engine.begin() as conn:
                            col = collections.claim_feature_params(
                                conn,
                                col,
                                {
                                    "max_side": options.max_side,
                                    "max_features": options.max_features,
                                },
                            )
                    writer.open(col.id)
                    _extract(
                        engine,
                        data_dir,
                        col.id,
                        scanned,
                        options,
                        summary,
                        pool,
                        advance,
                        failures,
                    )
            summary.failures += failures
            _store_failures(engine, col, ws.collection, failures)
        if registering is not None:
            registering.result()
    return summary


def _not_done(
    engine: Engine,
    col: Collection,
    items: list[Item],
    options: IngestOptions,
    summary: IngestSummary,
) -> list[Item]:
    """The items still to ingest: a path stored with features is present (unchanged photos
    cost no hash on a re-run); one whose failure is stored is skipped unless retried."""
    with engine.begin() as conn:
        done = catalogue.stored_paths(conn, col.id, [i.path for i in items])
        catalogue.clear_failures(conn, col.id, list(done))  # stored since they failed
        failed = (
            set()
            if options.retry_failed
            else catalogue.failed_paths(conn, col.id, [i.path for i in items])
        )
    summary.present += sum(1 for i in items if i.path in done)
    summary.failed_before += sum(1 for i in items if i.path in failed and i.path not in done)
    return [i for i in items if i.path not in done and i.path not in failed]


def _advance_when_done(advance: Callable[[int], None], n: int, _: Future[None]) -> None:
    advance(n)


def _store_failures(
    engine: Engine,
    col: Collection | None,
    name: str,
    failures: list[tuple[str, RejectedItem]],
) -> None:
    """Keep failures in the catalogue, where the failure report finds them."""
    if not failures:
        return
    with engine.begin() as conn:
        found = col or collections.find(conn, name)
        if found is not None:
            catalogue.record_failures(conn, found.id, failures)
        else:  # every photo so far failed: no position to create the collection from
            catalogue.record_failures_by_name(conn, name, failures)


def _chunks(entries: Iterable[T], size: int) -> Iterator[list[T]]:
    chunk: list[T] = []
    for entry in entries:
        chunk.append(entry)
        if len(chunk) >= size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def count_entries(sources: list[Path], role: str | None = None) -> int:
    """How many photos or manifest rows the sources give (for the progress bar's total):
    of a manifest with a role column, only the rows of ``role`` (see ``scan``)."""
    total = 0
    for source in sources:
        if source.is_dir():
            total += sum(
                1
                for _, _, files in os.walk(source)
                for name in files
                if Path(name).suffix.lower() in IMAGE_SUFFIXES
            )
        elif source.is_file() and source.suffix.lower() == ".csv":
            total += count_rows(source, role)
        else:
            total += 1
    return total


def _register(
    engine: Engine, collection_id: int, scanned: list[Scanned], summary: IngestSummary
) -> None:
    with engine.begin() as conn:
        outcome = catalogue.register_positions(conn, collection_id, scanned)
    summary.ingested += len(outcome.stored)
    summary.present += len(outcome.present)
    summary.duplicates += outcome.duplicates


def _extract(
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
            _commit(engine, data_dir, collection_id, batch, summary)
            batch = []
    if batch:
        _commit(engine, data_dir, collection_id, batch, summary)


class _ShardWriter:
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

    def __enter__(self) -> "_ShardWriter":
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


def _commit(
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
