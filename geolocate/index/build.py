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

from sqlalchemy import Connection, Engine, text

from geolocate.database import make_engine, parse_url
from geolocate.errors import ConfigError, NotReady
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
from geolocate.parallel import Pool

BUILD_LOCK_CLASS = 0x696478  # 'idx': pg_try_advisory_lock(class, cell id)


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


def index_folder(data_dir: Path, collection_id: int) -> Path:
    return data_dir / "indexes" / f"collection-{collection_id}"


def set_cells(
    conn: Connection, collection_id: int, cell_set_id: int | None
) -> list[tuple[int, int]]:
    """(cell id, feature count) of a cell set of the collection (None: the current one).

    Cells are immutable and shared between sets, and an index belongs to its cell, so the
    index built for a cell serves every set that lists it.
    """
    rows = conn.execute(
        text(
            "SELECT c.id AS cell_id, c.n_features FROM cell_set_cells sc "
            "JOIN cell_sets s ON s.id = sc.set_id JOIN cells c ON c.id = sc.cell_id "
            "WHERE s.collection_id = :c "
            "AND s.id = coalesce(CAST(:s AS int), current_cell_set(:c)) ORDER BY c.id"
        ),
        {"c": collection_id, "s": cell_set_id},
    )
    return [(int(r.cell_id), int(r.n_features)) for r in rows]


def members(conn: Connection, cell_id: int) -> list[int]:
    ids = conn.execute(
        text("SELECT image_ids FROM cell_member_lists WHERE cell_id = :c"), {"c": cell_id}
    ).scalar_one_or_none()
    return sorted(ids or [])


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
    if row.members_sha256 != members_sha256(members(conn, cell_id)):
        return "cell members changed"
    return None


def plan(
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    which: str | list[int],
    params: Params,
    verify: bool = True,
    cell_set_id: int | None = None,
) -> list[tuple[int, str]]:
    """The cells to build with the reason: 'stale', 'all', or explicit cell ids.

    Plans the cells of ``cell_set_id`` (a set of this collection; None: the current set).
    With ``verify``, an index that looks in order is also checked against its manifest
    (sizes and sha256): a damaged one is rebuilt.
    """
    with engine.connect() as conn:
        cells = set_cells(conn, collection_id, cell_set_id)
        if not cells:
            if cell_set_id is not None:
                raise NotReady(f"cell set {cell_set_id} has no cells in this collection")
            raise NotReady("the collection has no cells yet: run `geolocate cells build` first")
        known = {cell for cell, _ in cells}
        if isinstance(which, list):
            unknown = sorted(set(which) - known)
            if unknown:
                raise ConfigError(
                    f"cell(s) {', '.join(map(str, unknown))} are not in the "
                    + ("current cell set " if cell_set_id is None else f"cell set {cell_set_id} ")
                    + "(see `geolocate cells stats` or SELECT cell_id FROM cell_stats)"
                )
            return [(c, "asked for") for c in which]
        rows = index_rows(conn, sorted(known))
        todo = []
        for cell, n_features in cells:
            if n_features == 0:
                continue
            if which == "all":
                todo.append((cell, "asked for"))
                continue
            reason = stale_reason(conn, data_dir, cell, rows.get(cell), params)
            if reason is None and verify:
                try:
                    verify_files(data_dir / rows[cell].path, rows[cell].manifest)
                except CorruptIndex as exc:
                    reason = f"damaged ({exc})"
            if reason is not None:
                todo.append((cell, reason))
        return todo


def build_cell(
    url: str, data_dir: Path, collection_id: int, cell_id: int, reason: str, params: Params
) -> BuildResult:
    """Build one cell's index and put it in service (runs in a worker process)."""
    started = time.perf_counter()
    engine = make_engine(parse_url(url))
    try:
        with engine.connect() as lock_conn:
            lock = lock_conn.execution_options(isolation_level="AUTOCOMMIT")
            got = lock.execute(
                text("SELECT pg_try_advisory_lock(:k, :c)"), {"k": BUILD_LOCK_CLASS, "c": cell_id}
            ).scalar_one()
            if not got:
                return BuildResult(cell_id, "skipped-busy", "another process is building it")
            try:
                return _build_locked(
                    engine, data_dir, collection_id, cell_id, reason, params, started
                )
            finally:
                lock.execute(
                    text("SELECT pg_advisory_unlock(:k, :c)"), {"k": BUILD_LOCK_CLASS, "c": cell_id}
                )
    finally:
        engine.dispose()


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
        image_ids = members(conn, cell_id)
        desc, rows = gather(conn, data_dir, image_ids)
    if len(desc) == 0:
        return BuildResult(cell_id, "empty", "no features in the cell")
    folder, manifest = build(
        index_folder(data_dir, collection_id), f"cell-{cell_id}", desc, rows, params
    )
    rel = str(folder.relative_to(data_dir))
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
    engine: Engine,
    data_dir: Path,
    collection_id: int,
    todo: list[tuple[int, str]],
    params: Params,
    workers: int,
) -> Iterator[BuildResult]:
    url = engine.url.render_as_string(hide_password=False)
    with Pool(workers) as pool:
        yield from pool.map(_build_task, todo, url, data_dir, collection_id, params)


def _build_task(
    task: tuple[int, str], url: str, data_dir: Path, collection_id: int, params: Params
) -> BuildResult:
    cell_id, reason = task
    return build_cell(url, data_dir, collection_id, cell_id, reason, params)


def collection_params(
    conn: Connection, collection_id: int, cell_set_id: int | None = None
) -> Params | None:
    """The parameters most of a cell set's indexes were built with (None: no index yet).

    What `index build` keeps when given no --backend: a collection stays on its backend.
    """
    params = conn.execute(
        text(
            "SELECT x.params FROM cell_set_cells sc JOIN cell_indexes x ON x.cell_id = sc.cell_id "
            "WHERE sc.set_id = coalesce(CAST(:s AS int), current_cell_set(:c)) "
            "GROUP BY x.params ORDER BY count(*) DESC, x.params::text LIMIT 1"
        ),
        {"c": collection_id, "s": cell_set_id},
    ).scalar_one_or_none()
    return None if params is None else params_from_dict(dict(params))


def load(engine: Engine, data_dir: Path, cell_id: int) -> LoadedIndex:
    """The verified index in service for a cell; CorruptIndex if damaged or missing."""
    with engine.connect() as conn:
        row = index_rows(conn, [cell_id]).get(cell_id)
    if row is None:
        raise CorruptIndex(f"cell {cell_id} has no index: run `geolocate index build`")
    return LoadedIndex(data_dir / row.path, row.manifest)
