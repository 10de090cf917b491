"""Reclaim files of the data folder that no catalogue row points to.

What can be left behind, and why:

- **feature shards** no ``feature_shards`` row names: a run killed between a shard's
  rename and its commit (ingest reclaims these itself when it runs alone);
- **feature shard rows no image points to**, and their files: two overlapping ingests of
  the same photos both wrote a shard, one of them lost every row to the other;
- **index folders** no index row names: a build killed before its commit, or an old
  folder a killed build never removed; ``*.tmp`` folders of an ``index build`` killed
  mid-write;
- whole ``collection-<id>`` folders of a collection deleted by hand.

Nothing younger than the grace period is touched unless gc holds the lock of the job that
could be writing it: the collection's shard lock (no ingest runs), or the build lock of
the cell an index folder belongs to (no build of it runs). Index folders in service are
found by :func:`referenced_index_folders`, which every kind of index extends through
:data:`INDEX_FOLDER_SOURCES`. The data folder must belong to this catalogue: against
another database every file looks unreferenced (run with ``dry_run`` first).
"""

import re
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine

from geolocate.catalogue import locks
from geolocate.catalogue.locks import Lock
from geolocate.catalogue.sql import rows
from geolocate.features.store import ORPHAN_AGE_S
from geolocate.workspace import writing

GRACE_S = ORPHAN_AGE_S  # a file younger than this may belong to a job still committing

INDEX_FOLDER_SOURCES: list[str] = [
    "SELECT path FROM cell_indexes",
    # a partition set's folder, while its row exists: its build keeps the inside tidy
    # (geolocate.distributed.build removes what its partitions do not list)
    "SELECT 'indexes/collection-' || collection_id || '/partitions-' || id FROM partition_sets",
]
"""Queries whose rows name an index folder in service (relative to the data folder). A new
kind of index (kd-tree partitions, ...) appends the query of its table here, so gc keeps
its folders and everything under them."""

_COLLECTION_DIR = re.compile(r"^collection-(\d+)$")
_CELL_DIR = re.compile(r"^cell-(\d+)\.")  # cell-<id>.<uuid>[.tmp]: index.flann.build


@dataclass
class Orphan:
    path: str  # relative to the data folder
    kind: str
    bytes: int
    action: str  # removed | would remove | kept: why


@dataclass
class GcReport:
    dry_run: bool
    grace_s: float
    orphans: list[Orphan] = field(default_factory=list)

    @property
    def reclaimed_bytes(self) -> int:
        return sum(o.bytes for o in self.orphans if o.action in ("removed", "would remove"))

    def as_dict(self) -> dict[str, Any]:
        return {
            "dry_run": self.dry_run,
            "grace_s": self.grace_s,
            "reclaimed_bytes": self.reclaimed_bytes,
            "orphans": [o.__dict__ for o in self.orphans],
        }


def referenced_index_folders(conn: Connection) -> set[str]:
    """Every index folder some row points to, relative to the data folder."""
    found: set[str] = set()
    for sql in INDEX_FOLDER_SOURCES:
        found |= {str(r[0]).rstrip("/") for r in rows(conn, sql)}
    return found


def collect(
    engine: Engine, data_dir: Path, *, dry_run: bool = False, grace_s: float = GRACE_S
) -> GcReport:
    """Find (and unless ``dry_run`` remove) what no row points to; what was found and done."""
    with writing(engine):  # no downgrade under the sweep
        return _collect(engine, data_dir, dry_run, grace_s)


def _collect(engine: Engine, data_dir: Path, dry_run: bool, grace_s: float) -> GcReport:
    report = GcReport(dry_run, grace_s)
    with engine.connect() as plain:
        conn = plain.execution_options(isolation_level="AUTOCOMMIT")
        known = {int(r.id) for r in rows(conn, "SELECT id FROM collections")}
        _shards(conn, data_dir, known, report)
        _indexes(conn, data_dir, known, report)
    return report


def _shards(conn: Connection, data_dir: Path, known: set[int], report: GcReport) -> None:
    root = data_dir / "features"
    for folder in _children(root):
        match = _COLLECTION_DIR.match(folder.name)
        if match is None:
            continue
        col = int(match.group(1))
        if col not in known:
            _remove(report, data_dir, folder, "folder of a deleted collection")
            continue
        with _try(conn, Lock.SHARDS, col) as alone:
            dead = rows(
                conn,
                "SELECT s.id, s.path FROM feature_shards s WHERE s.collection_id = %(c)s AND "
                "NOT EXISTS (SELECT 1 FROM images i WHERE i.shard_id = s.id)",
                {"c": col},
            )
            for row in dead:
                action = _remove(report, data_dir, data_dir / row.path, "shard no image uses",
                                 kept=None if alone else "kept: an ingest is running")  # fmt: skip
                if action == "removed":
                    rows(conn, "DELETE FROM feature_shards WHERE id = %(s)s", {"s": row.id})
            named = {str(r.path) for r in rows(
                conn, "SELECT path FROM feature_shards WHERE collection_id = %(c)s", {"c": col}
            )}  # fmt: skip
            for path in _children(folder):
                rel = str(path.relative_to(data_dir))
                if rel in named or not (path.suffix == ".npy" or path.name.endswith(".npy.tmp")):
                    continue
                young = not alone and _age(path) < report.grace_s
                _remove(report, data_dir, path, "shard no row names",
                        kept="kept: younger than the grace period" if young else None)  # fmt: skip


def _indexes(conn: Connection, data_dir: Path, known: set[int], report: GcReport) -> None:
    root = data_dir / "indexes"
    in_use = _in_use(conn)
    for group in _children(root):
        match = _COLLECTION_DIR.match(group.name)
        if match is not None and int(match.group(1)) not in known:
            _remove(report, data_dir, group, "folder of a deleted collection")
            continue
        if match is None:  # another layout under indexes/: judged as one entry
            _index_entry(conn, data_dir, group, in_use, report, top=True)
            continue
        for entry in _children(group):
            _index_entry(conn, data_dir, entry, in_use, report)


def _index_entry(
    conn: Connection,
    data_dir: Path,
    entry: Path,
    in_use: set[str],
    report: GcReport,
    top: bool = False,
) -> None:
    rel = str(entry.relative_to(data_dir))
    if rel in in_use:
        return
    kind = "unfinished index build" if entry.name.endswith(".tmp") else "index folder no row names"
    cell = _CELL_DIR.match(entry.name)
    if cell is None or top:
        young = _age(entry) < report.grace_s
        _remove(report, data_dir, entry, kind,
                kept="kept: younger than the grace period" if young else None)  # fmt: skip
        return
    with _try(conn, Lock.INDEX, int(cell.group(1))) as free:
        # Under the cell's build lock nothing can start using the folder; ask again, since
        # a build may have committed it between the first look and the lock.
        if free and rel in _in_use(conn):
            return
        busy = f"kept: a build of cell {cell.group(1)} holds its lock"
        _remove(report, data_dir, entry, kind, kept=None if free else busy)


def _in_use(conn: Connection) -> set[str]:
    """The folders in service and every folder above them (relative paths)."""
    found: set[str] = set()
    for path in referenced_index_folders(conn):
        parts = path.split("/")
        found.update("/".join(parts[:i]) for i in range(1, len(parts) + 1))
    return found


@contextmanager
def _try(conn: Connection, kind: Lock, key: int) -> Iterator[bool]:
    """Hold the lock for the block if it is free; yields whether it is held."""
    held = locks.try_lock(conn, kind, key)
    try:
        yield held
    finally:
        if held:
            locks.unlock(conn, kind, key)


def _remove(
    report: GcReport, data_dir: Path, path: Path, kind: str, kept: str | None = None
) -> str:
    size = _size(path)
    if kept is not None:
        action = kept
    elif report.dry_run:
        action = "would remove"
    else:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        action = "removed"
    report.orphans.append(Orphan(str(path.relative_to(data_dir)), kind, size, action))
    return action


def _children(folder: Path) -> list[Path]:
    return sorted(folder.iterdir()) if folder.is_dir() else []


def _age(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except FileNotFoundError:
        return float("inf")


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0
