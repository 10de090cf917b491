"""Ingest orchestration: scan → skip known → extract in a process pool → commit in batches.

Each batch is made durable in two steps — the shard file (fsync + rename), then one
catalogue transaction with its rows — so a run killed at any moment loses at most the batch
in flight, and a re-run skips everything committed (by content hash).
"""

import functools
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import (
    Future,
    ThreadPoolExecutor,
)
from pathlib import Path
from typing import TypeVar

from sqlalchemy import Engine

from geolocate import datadir
from geolocate.catalogue import collection_settings, collections
from geolocate.catalogue.collections import Collection
from geolocate.errors import RejectedItem
from geolocate.ingest import batches, bulk, catalogue
from geolocate.ingest.options import EXIT_SOME_FAILED as EXIT_SOME_FAILED
from geolocate.ingest.options import IngestOptions as IngestOptions
from geolocate.ingest.options import IngestSummary as IngestSummary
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
    Failed,
    scan_item,
)
from geolocate.parallel import Pool, workers_or_all
from geolocate.progress import Event, Progress, silent
from geolocate.workspace import Workspace, writes

T = TypeVar("T")
R = TypeVar("R")

EXTRACT_CHUNK = 512  # photos scanned ahead of extraction
POSITIONS_CHUNK = 100_000  # rows per staging COPY and transaction (positions of folders)


@writes
def ingest(
    ws: Workspace, sources: list[Path], options: IngestOptions, progress: Progress = silent
) -> IngestSummary:
    """Ingest photos from folders and manifests into the workspace's collection.

    Positions only, a manifest is registered in bulk (ingest.bulk); folders and photos go
    through the per-photo pipeline. A manifest with a role column gives its
    ``options.role`` rows (default ``db``); the summary counts the rows left out by role.
    """
    collections.check_name(ws.collection)  # before any failure is stored under it
    if not options.positions_only:
        datadir.check_writable(ws.data_dir / "features")  # before a collection is created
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
        given = options.upright
        # Given at all, it is the user's choice (kept when the data's check disagrees),
        # even where it equals the default.
        if (
            col is not None
            and given is not None
            and (given, "user")
            != (
                col.upright,
                col.upright_source,
            )
        ):
            col = collection_settings.set_upright(conn, col, given)
    summary.upright = None if col is None else col.upright
    return summary


@writes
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
        batches.ShardWriter(engine, data_dir) as writer,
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
                    registering = background.submit(
                        batches.register, engine, col.id, scanned, summary
                    )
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
                    batches.extract(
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
