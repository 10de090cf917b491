"""Build, find and load the per-cell indexes of a collection's cell sets (the current one by
default; any set by id, e.g. an evaluation's baseline set).

The catalogue row (``cell_indexes``) is the truth: it names the folder in service and the
manifest its files must match. A build writes a new folder, commits the row that points to
it, and only then removes the folder it replaced, so a build killed midway leaves the
previous index in service and a query never sees half an index.
"""

import hashlib
import json
import shutil
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import Connection, Engine, text

from geolocate import credentials
from geolocate.catalogue import cellsets, collections, locks
from geolocate.catalogue.locks import Lock
from geolocate.catalogue.sql import scalar
from geolocate.database import make_engine, parse_url
from geolocate.errors import InvalidOption, NotReady
from geolocate.index.flann import IndexParams
from geolocate.index.folder import (
    CorruptIndex,
    LoadedIndex,
    Manifest,
    Params,
    build,
    params_from_dict,
)
from geolocate.index.folder import verify as verify_files
from geolocate.index.gather import gather
from geolocate.parallel import Pool, exit_if_orphaned, workers_or_all
from geolocate.progress import Event, Progress, note, silent
from geolocate.workspace import Workspace, writes

if TYPE_CHECKING:
    from geolocate.distributed.executor import Executor


@dataclass(frozen=True)
class IndexOptions:
    """Which cells to (re)build, and how."""

    which: str | tuple[int, ...] = "stale"  # 'stale', 'all', or cell ids
    params: Params | None = None  # None: what the set's indexes use (else FLANN's defaults)
    workers: int = 1  # cells built at once (0: all cores)
    cell_set_id: int | None = None  # None: the current set
    verify: bool = True  # also check indexes that look in order against their manifest


@dataclass(frozen=True)
class IndexRow:
    cell_id: int
    path: str
    manifest: Manifest
    params: dict[str, object]
    members_sha256: str


@dataclass(frozen=True)
class BuildResult:
    cell_id: int
    status: str  # built | skipped-busy | empty
    reason: str
    n_features: int = 0
    seconds: float = 0.0

    def __repr__(self) -> str:
        return (
            f"<BuildResult cell {self.cell_id}: {self.status} ({self.reason}), "
            f"{self.n_features:,} features, {self.seconds:.2f} s>"
        )


def index_folder(data_dir: Path, collection_id: int) -> Path:
    return data_dir / "indexes" / f"collection-{collection_id}"


def members_sha256(image_ids: Iterable[int]) -> str:
    return hashlib.sha256(",".join(map(str, sorted(image_ids))).encode()).hexdigest()


def index_rows(conn: Connection, cell_ids: list[int]) -> dict[int, IndexRow]:
    rows = conn.execute(
        text(
            "SELECT cell_id, path, manifest, params, members_sha256 FROM cell_indexes "
            "WHERE cell_id = ANY(:ids)"
        ),
        {"ids": cell_ids},
    )
    return {
        int(r.cell_id): IndexRow(
            int(r.cell_id), r.path, Manifest(**r.manifest), dict(r.params), r.members_sha256
        )
        for r in rows
    }


def stale_reason(
    conn: Connection, data_dir: Path, cell_id: int, row: IndexRow | None, params: Params
) -> str | None:
    """Why the cell's index must be (re)built, or None when it is in order (cheap checks)."""
    if row is None:
        return "no index yet"
    if row.manifest.backend != params.backend:
        return f"backend changed ({row.manifest.backend} -> {params.backend})"
    if row.params.get("layout") != params.as_dict()["layout"]:
        return "built by an older version (index layout changed)"
    if row.params != params.as_dict():
        return "parameters changed"
    if not (data_dir / row.path).is_dir():
        return "index folder missing"
    if row.members_sha256 != members_sha256(cellsets.members(conn, cell_id)):
        return "cell members changed"
    return None


def plan(ws: Workspace, options: IndexOptions) -> list[tuple[int, str]]:
    """The cells to build with the reason: the stale ones, all, or the ids asked for.

    Plans the cells of ``options.cell_set_id`` (a set of the collection; None: the current
    set). With ``verify``, an index that looks in order is also checked against its
    manifest (sizes and sha256): a damaged one is rebuilt.
    """
    which = options.which
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        cell_set = cellsets.get(conn, col, options.cell_set_id)
        cells = cellsets.cells(conn, cell_set.id)
        params = resolved_params(conn, cell_set.id, options.params)
        if not cells:
            raise NotReady(f"cell set {cell_set.id} of {col.name!r} has no cells")
        known = {cell for cell, _ in cells}
        if not isinstance(which, str):
            unknown = sorted(set(which) - known)
            if unknown:
                raise InvalidOption(
                    "cells",
                    ",".join(map(str, unknown)),
                    f"are not in cell set {cell_set.id} of {col.name!r} "
                    "(SELECT cell_id FROM cell_stats lists the current cells)",
                )
            return [(c, "asked for") for c in which]
        if which not in ("stale", "all"):
            raise InvalidOption("cells", which, "must be stale, all, or cell ids like 3,7,12")
        rows = index_rows(conn, sorted(known))
        todo = []
        for cell, n_features in cells:
            if n_features == 0:
                continue
            if which == "all":
                todo.append((cell, "asked for"))
                continue
            reason = stale_reason(conn, ws.data_dir, cell, rows.get(cell), params)
            if reason is None and options.verify:
                try:
                    verify_files(ws.data_dir / rows[cell].path, rows[cell].manifest)
                except CorruptIndex as exc:
                    reason = f"damaged ({exc})"
            if reason is not None:
                todo.append((cell, reason))
        return todo


@writes
def build_indexes(
    ws: Workspace,
    options: IndexOptions,
    progress: Progress = silent,
    *,
    executor: "Executor | None" = None,
) -> list[BuildResult]:
    """The index stage: (re)build what :func:`plan` finds, ``options.workers`` at a time
    in local processes, or on ``executor`` (a Dask cluster) when given."""
    todo = plan(ws, options)
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        cell_set = cellsets.get(conn, col, options.cell_set_id)
        params = resolved_params(conn, cell_set.id, options.params)
    progress(Event("building indexes", total=len(todo)))
    results = []
    workers = workers_or_all(options.workers)
    for result in build_many(ws, col.id, todo, params, workers, executor):
        results.append(result)
        progress(Event("building indexes", advance=1))
    if options.cell_set_id is None:
        from geolocate.index import coarse  # it builds through this stage: import here

        for built in coarse.ensure(ws, workers, progress):
            note(progress, f"coarse index: cell {built.cell_id} {built.status}")
        if any(r.status == "built" for r in results):
            from geolocate.index import upright  # it imports the query's matching

            upright.settle(ws, progress)  # the photos' rotation, from verified cell mates
    return results


def build_cell(
    url: str, data_dir: Path, collection_id: int, cell_id: int, reason: str, params: Params
) -> BuildResult:
    """Build one cell's index and put it in service (runs in a worker process)."""
    started = time.perf_counter()
    engine = make_engine(parse_url(url))
    try:
        with engine.connect() as lock_conn:
            lock = lock_conn.execution_options(isolation_level="AUTOCOMMIT")
            if not locks.try_lock(lock, Lock.INDEX, cell_id):
                return BuildResult(cell_id, "skipped-busy", "another process is building it")
            try:
                return _build_locked(
                    engine, data_dir, collection_id, cell_id, reason, params, started
                )
            finally:
                locks.unlock(lock, Lock.INDEX, cell_id)
    finally:
        engine.dispose()


def _reclaim_leftovers(conn: Connection, data_dir: Path, collection_id: int, cell_id: int) -> None:
    """Remove this cell's folders that are not in service: ``*.tmp`` of a build killed
    midway, or complete folders a killed build never committed. Called under the cell's
    build lock, so no other build of the cell can be writing or committing one."""
    in_service = conn.execute(
        text("SELECT path FROM cell_indexes WHERE cell_id = :c"), {"c": cell_id}
    ).scalar_one_or_none()
    for entry in index_folder(data_dir, collection_id).glob(f"cell-{cell_id}.*"):
        if str(entry.relative_to(data_dir)) != in_service:
            shutil.rmtree(entry, ignore_errors=True)


def _build_locked(
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    cell_id: int,
    reason: str,
    params: Params,
    started: float,
) -> BuildResult:
    with engine.connect() as conn:
        image_ids = cellsets.members(conn, cell_id)
        desc, rows = gather(conn, data_dir, image_ids)
        _reclaim_leftovers(conn, data_dir, collection_id, cell_id)
    if len(desc) == 0:
        return BuildResult(cell_id, "empty", "no features in the cell")
    folder, manifest = build(
        index_folder(data_dir, collection_id), f"cell-{cell_id}", desc, rows, params
    )
    rel = str(folder.relative_to(data_dir))
    exit_if_orphaned()  # the job that asked for this build was killed: commit nothing
    with engine.begin() as conn:
        old = conn.execute(
            text("SELECT path FROM cell_indexes WHERE cell_id = :c FOR UPDATE"), {"c": cell_id}
        ).scalar_one_or_none()
        conn.execute(
            text(
                "INSERT INTO cell_indexes (cell_id, backend, params, path, manifest, n_features, "
                "members_sha256, built_at) VALUES (:c, :b, CAST(:p AS jsonb), :path, "
                "CAST(:m AS jsonb), :n, :h, now()) ON CONFLICT (cell_id) DO UPDATE SET "
                "backend = EXCLUDED.backend, params = EXCLUDED.params, path = EXCLUDED.path, "
                "manifest = EXCLUDED.manifest, n_features = EXCLUDED.n_features, "
                "members_sha256 = EXCLUDED.members_sha256, built_at = now()"
            ),
            {
                "c": cell_id,
                "b": params.backend,
                "p": json.dumps(params.as_dict()),
                "path": rel,
                "m": manifest.to_json(),
                "n": len(desc),
                "h": members_sha256(image_ids),
            },
        )
    if old and old != rel:
        shutil.rmtree(data_dir / old, ignore_errors=True)  # out of service since the commit
    return BuildResult(cell_id, "built", reason, len(desc), time.perf_counter() - started)


def build_many(
    ws: Workspace,
    collection_id: int,
    todo: list[tuple[int, str]],
    params: Params,
    workers: int,
    executor: "Executor | None" = None,
) -> Iterator[BuildResult]:
    """Build the cells of ``todo``: on ``executor`` (e.g. Dask) if given, else a local pool."""
    if executor is not None:
        yield from executor.map(
            _build_task,
            todo,
            credentials.public(ws.url),  # the password stays here: workers hold their own
            ws.data_dir,
            collection_id,
            params,
            label=lambda t: f"cell {t[0]}",
        )
        return
    with Pool(workers) as pool:
        yield from pool.map(_build_task, todo, ws.url, ws.data_dir, collection_id, params)


def _build_task(
    task: tuple[int, str], url: str, data_dir: Path, collection_id: int, params: Params
) -> BuildResult:
    cell_id, reason = task
    url = credentials.resolve(url, data_dir)  # a worker's own password for the URL
    return build_cell(url, data_dir, collection_id, cell_id, reason, params)


def set_params(conn: Connection, set_id: int) -> Params | None:
    """The parameters most of a cell set's indexes were built with (None: no index yet):
    what an index build keeps when told no backend or trees — a collection stays on its
    backend."""
    params = scalar(
        conn,
        "SELECT x.params FROM cell_set_cells sc JOIN cell_indexes x ON x.cell_id = sc.cell_id "
        "WHERE sc.set_id = %(s)s GROUP BY x.params ORDER BY count(*) DESC, x.params::text "
        "LIMIT 1",
        {"s": set_id},
    )
    return None if params is None else params_from_dict(dict(params))


def resolved_params(conn: Connection, set_id: int, given: Params | None) -> Params:
    """``given``, else the set's own (:func:`set_params`), else FLANN's defaults."""
    return given or set_params(conn, set_id) or IndexParams()


def load(engine: Engine, data_dir: Path, cell_id: int) -> LoadedIndex:
    """The verified index in service for a cell; CorruptIndex if damaged or missing."""
    with engine.connect() as conn:
        row = index_rows(conn, [cell_id]).get(cell_id)
    if row is None:
        raise CorruptIndex(f"cell {cell_id} has no index: run `geolocate index build`")
    return LoadedIndex(data_dir / row.path, row.manifest)
