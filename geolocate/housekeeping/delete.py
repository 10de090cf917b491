"""Delete a collection: its rows, cells, indexes, evaluation runs, feature shards and folders.

The collection's locks are taken first — its use (:data:`Lock.USE`, held shared by every
query, evaluation and calibration), its feature shards (:data:`Lock.SHARDS`, held shared
by every ingest), its cell builds (:data:`Lock.CELLS`) and the index build of each
of its cells (:data:`Lock.INDEX`) — all exclusively and without waiting: while another job
holds one, nothing is deleted and the error names that job. The rows go in one
transaction; the files after it commits (a crash in between leaves only files that no row
points to, which ``geolocate db gc`` reclaims).
"""

import shutil
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine

from geolocate.catalogue import collections, locks
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.locks import Lock
from geolocate.errors import CollectionBusy, CollectionNotFound
from geolocate.features.store import shard_folder
from geolocate.index.build import index_folder
from geolocate.workspace import writing

_JOBS = {
    Lock.USE: "a query, an evaluation, a calibration or a server",
    Lock.SHARDS: "an ingest",
    Lock.CELLS: "a cells build or update",
}


@dataclass
class Removed:
    """What a delete removed: rows per table, files and folders, bytes freed."""

    collection: str
    rows: dict[str, int] = field(default_factory=dict)
    files: dict[str, int] = field(default_factory=dict)
    bytes: int = 0
    left: list[str] = field(default_factory=list)  # folders the filesystem kept (read-only?)

    def as_dict(self) -> dict[str, Any]:
        return {"collection": self.collection, "rows": self.rows, "files": self.files,
                "bytes": self.bytes, "left": self.left}  # fmt: skip


def delete_collection(engine: Engine, data_dir: Path, name: str) -> Removed:
    """Delete collection ``name`` and everything of it; CollectionBusy while a job runs."""
    with engine.connect() as conn:
        col = collections.find(conn, name)
        if col is None:
            forgotten = _forget_failures(engine, name)
            if forgotten:  # a collection never created, whose failures were kept by name
                return Removed(name, {"ingest failures": forgotten})
            raise CollectionNotFound(name, collections.names(conn))
        found = collections.footprint(conn, col)
    removed = Removed(name)
    with writing(engine), _locked(engine, col, found.cell_ids), engine.begin() as conn:
        removed.rows = collections.delete(conn, col)
    removed.files["feature shards"] = _remove(removed, shard_folder(data_dir, col.id), "*.npy")
    removed.files["index folders"] = _remove(removed, index_folder(data_dir, col.id), "*")
    runs = 0
    for folder in found.run_dirs:
        path = Path(folder) if Path(folder).is_absolute() else data_dir / folder
        # Only the default run folders inside the data folder: one the user chose may hold
        # other files of theirs.
        if path.resolve().is_relative_to((data_dir / "evaluations").resolve()) and path.is_dir():
            runs += _remove(removed, path, ".")
    removed.files["evaluation folders"] = runs
    return removed


@contextmanager
def _locked(engine: Engine, col: Collection, cell_ids: list[int]) -> Iterator[None]:
    """Hold every lock of the collection exclusively, or raise CollectionBusy at once."""
    with engine.connect() as lock_conn, ExitStack() as held:
        conn = lock_conn.execution_options(isolation_level="AUTOCOMMIT")
        wanted = [(Lock.USE, col.id), (Lock.SHARDS, col.id), (Lock.CELLS, col.id)]
        wanted += [(Lock.INDEX, cell) for cell in cell_ids]
        for kind, key in wanted:
            if not locks.try_lock(conn, kind, key):
                job = _JOBS.get(kind, f"an index build of cell {key}")
                raise CollectionBusy(
                    f"collection {col.name!r} is in use by {job}"
                    f"{locks.describe_holder(conn, kind, key)}: nothing was deleted; wait "
                    "for it to finish, then delete again"
                )
            held.callback(locks.unlock, conn, kind, key)
        yield


def _forget_failures(engine: Engine, name: str) -> int:
    with engine.begin() as conn:
        return collections.forget_failures(conn, name)


def _remove(removed: Removed, folder: Path, pattern: str) -> int:
    """Delete a folder tree; how many of its ``pattern`` entries are really gone after it
    (a read-only or busy filesystem keeps some: they are listed in ``removed.left``, and
    the bytes count only files that went)."""
    if not folder.is_dir():
        return 0
    entries = list(folder.glob(pattern))
    files = {p: p.stat().st_size for p in folder.rglob("*") if p.is_file()}
    shutil.rmtree(folder, ignore_errors=True)
    removed.bytes += sum(size for p, size in files.items() if not p.exists())
    if folder.exists():
        removed.left.append(str(folder))
    return sum(1 for p in entries if not p.exists())
