"""Ingest orchestration: scan → skip known → extract in a process pool → commit in batches.

Each batch is made durable in two steps — the shard file (fsync + rename), then one
catalogue transaction with its rows — so a run killed at any moment loses at most the batch
in flight, and a re-run skips everything committed (by content hash).
"""

import multiprocessing
import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text
from sqlalchemy import Engine, text

from geolocate.errors import RejectedItem
from geolocate.features.image import DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE
from geolocate.features.sift import DEFAULT_MAX_FEATURES
from geolocate.features.store import ORPHAN_AGE_S, remove_orphans, write_shard
from geolocate.ingest import catalogue
from geolocate.ingest.sources import BadRow, Item, scan
from geolocate.ingest.worker import (
    Extracted,
    ExtractOptions,
    Failed,
    Scanned,
    extract_item,
    init_worker,
    scan_item,
)

T = TypeVar("T")
R = TypeVar("R")

EXIT_SOME_FAILED = 3  # documented: some items failed, the rest were ingested
ADVISORY_LOCK_CLASS = 0x67656F  # 'geo': first key of pg_advisory_lock(class, collection)


@dataclass(frozen=True)
class IngestOptions:
    collection: str
    srid: int | None = None
    positions_only: bool = False
    workers: int = 0  # 0: all cores
    max_side: int = DEFAULT_MAX_SIDE
    max_features: int = DEFAULT_MAX_FEATURES
    max_pixels: int = DEFAULT_MAX_PIXELS
    batch_size: int = 64
    allow_outside: bool = False
    progress: bool = True


@dataclass
class IngestSummary:
    collection: str
    ingested: int = 0
    present: int = 0
    duplicates: list[tuple[str, str]] = field(default_factory=list)
    failures: list[tuple[str, RejectedItem]] = field(default_factory=list)
    features: int = 0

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
        }


def ingest(
    engine: Engine, data_dir: Path, sources: list[Path], options: IngestOptions
) -> IngestSummary:
    """Ingest photos from folders and manifests into ``options.collection``."""
    items: list[Item] = []
    summary = IngestSummary(options.collection)
    for entry in scan(sources, allow_outside=options.allow_outside):
        if isinstance(entry, BadRow):
            summary.failures.append((entry.path, entry.error))
        else:
            items.append(entry)
    return _run(engine, data_dir, items, options, summary)


def extract_pending(engine: Engine, data_dir: Path, options: IngestOptions) -> IngestSummary:
    """Extract features for every image of the collection registered without them."""
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, options.collection)
        items = catalogue.pending_items(conn, col.id)
    return _run(engine, data_dir, items, options, IngestSummary(options.collection))


def _run(
    engine: Engine,
    data_dir: Path,
    items: list[Item],
    options: IngestOptions,
    summary: IngestSummary,
) -> IngestSummary:
    workers = options.workers or os.cpu_count() or 1
    with _Pool(workers) as pool, _progress(options.progress) as progress:
        scanning = progress.add_task("reading positions", total=len(items))
        scanned: list[Scanned] = []
        for result in pool.map(scan_item, items, options.max_pixels, not options.positions_only):
            progress.advance(scanning)
            if isinstance(result, Failed):
                summary.failures.append((str(result.path), result.error))
            else:
                scanned.append(result)

        with engine.begin() as conn:
            col = catalogue.get_or_create_collection(
                conn,
                options.collection,
                options.srid,
                [(s.position.lon, s.position.lat) for s in scanned],
            )
        if options.positions_only:
            _register(engine, col.id, scanned, summary, options.batch_size)
        else:
            _extract(engine, data_dir, col.id, scanned, options, summary, pool, progress)

    with engine.begin() as conn:
        catalogue.record_failures(conn, col.id, summary.failures)
    return summary


def _register(
    engine: Engine, collection_id: int, scanned: list[Scanned], summary: IngestSummary, batch: int
) -> None:
    for start in range(0, len(scanned), max(batch, 10_000)):
        with engine.begin() as conn:
            outcome = catalogue.register_positions(
                conn, collection_id, scanned[start : start + max(batch, 10_000)]
            )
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
    pool: "_Pool",
    progress: Progress,
) -> None:
    with engine.begin() as conn:
        known = catalogue.existing_hashes(
            conn, collection_id, [s.sha256 for s in scanned if s.sha256]
        )
    todo = []
    for s in scanned:
        other = known.get(s.sha256) if s.sha256 else None
        if other is None:
            todo.append(s)
        elif other == str(s.path):
            summary.present += 1
        else:
            summary.duplicates.append((str(s.path), other))
    # The same content twice in this run: extract it once, report the other as a duplicate.
    first_of: dict[bytes, str] = {}
    unique = []
    for s in todo:
        assert s.sha256 is not None
        if s.sha256 in first_of:
            summary.duplicates.append((str(s.path), first_of[s.sha256]))
        else:
            first_of[s.sha256] = str(s.path)
            unique.append(s)

    task = progress.add_task("extracting features", total=len(unique))
    extract_options = ExtractOptions(options.max_side, options.max_features, options.max_pixels)
    batch: list[Extracted] = []
    with _shard_writer(engine, data_dir, collection_id):
        for result in pool.map(extract_item, unique, extract_options):
            progress.advance(task)
            if isinstance(result, Failed):
                summary.failures.append((str(result.path), result.error))
                continue
            batch.append(result)
            if len(batch) >= options.batch_size:
                _commit(engine, data_dir, collection_id, batch, summary)
                batch = []
        if batch:
            _commit(engine, data_dir, collection_id, batch, summary)


@contextmanager
def _shard_writer(engine: Engine, data_dir: Path, collection_id: int) -> Iterator[None]:
    """Hold a shared advisory lock on the collection's shards while writing them.

    A writer that finds itself alone (the exclusive lock is free) first deletes every shard
    no row points to: what a killed run left between its rename and its commit. With
    other writers active only old orphans go (a young one may be about to commit).
    """
    key = {"k": ADVISORY_LOCK_CLASS, "c": collection_id}
    with engine.connect() as raw:
        conn = raw.execution_options(isolation_level="AUTOCOMMIT")
        alone = conn.execute(text("SELECT pg_try_advisory_lock(:k, :c)"), key).scalar_one()
        referenced = set(
            conn.execute(
                text("SELECT path FROM feature_shards WHERE collection_id = :c"), key
            ).scalars()
        )
        remove_orphans(data_dir, collection_id, referenced, 0 if alone else ORPHAN_AGE_S)
        conn.execute(text("SELECT pg_advisory_lock_shared(:k, :c)"), key)
        if alone:
            conn.execute(text("SELECT pg_advisory_unlock(:k, :c)"), key)
        try:
            yield
        finally:
            conn.execute(text("SELECT pg_advisory_unlock_shared(:k, :c)"), key)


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
    summary.features += sum(len(e.features) for e in batch if str(e.scanned.path) in stored)


class _Pool:
    """Bounded parallel map over a process pool (inline when workers == 1)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._executor: ProcessPoolExecutor | None = None

    def __enter__(self) -> "_Pool":
        if self.workers > 1:
            self._executor = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("forkserver"),
                initializer=init_worker,
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)

    def map(self, fn: Callable[..., R], items: Iterable[T], *args: Any) -> Iterator[R]:
        """Results in completion order; at most a few tasks per worker are in flight."""
        if self._executor is None:
            init_worker()
            for item in items:
                yield fn(item, *args)
            return
        window = self.workers * 4
        pending: set[Future[R]] = set()
        for item in items:
            pending.add(self._executor.submit(fn, item, *args))
            if len(pending) >= window:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        for future in as_completed(pending):
            yield future.result()


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:6.1f}/s" if speed else "     -/s")


def _progress(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description:22}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        _RateColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=False,
    )
