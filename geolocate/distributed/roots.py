"""The root's side of a distributed search (what phase B's query path calls).

A root (any client process that routes queries; replicate them for throughput) loads a
partition set's catalogue rows and verified top tree once, then per query: computes the
visits (IKdt: every partition; DKdt: the leaves within S_t), sends each visited index only
the features that visit it, on the executor — the worker that owns the index by
rendezvous hashing is preferred, so it stays resident there — and merges the answers.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from geolocate.distributed import partitions as parts
from geolocate.distributed import toptree
from geolocate.distributed.executor import Executor
from geolocate.distributed.placement import owner
from geolocate.distributed.search import (
    Neighbours,
    PartitionHits,
    Visits,
    dkdt_visits,
    ikdt_visits,
    merge,
)
from geolocate.distributed.site import Site
from geolocate.distributed.tasks import SearchJob, search_index
from geolocate.errors import NotReady
from geolocate.index.flann import CorruptIndex
from geolocate.index.folder import default_checks


@dataclass(frozen=True)
class OpenSet:
    """A ready partition set as a root holds it: rows, index refs and the top tree."""

    row: parts.PartitionSetRow
    refs: dict[int, parts.IndexRef]
    tree: toptree.TopTree | None  # DKdt only

    def visits(self, desc: np.ndarray, budget: int, st: float) -> Visits:
        """Who searches which query feature, with what share of the budget B."""
        if self.tree is None:
            return ikdt_visits(len(desc), self.row.n_partitions, budget)
        return dkdt_visits(self.tree, desc, st, budget)


def open_set(engine: Engine, data_dir: Path, set_id: int) -> OpenSet:
    """Read a ready set; its top tree is checked against its sha256 before any routing."""
    with engine.connect() as conn:
        row = parts.get_set(conn, set_id)
        refs = parts.partition_refs(conn, set_id)
    if row.status != "ready":
        raise NotReady(
            f"partition set {set_id} is still being built: run `geolocate index build` again"
        )
    missing = [p for p in range(row.n_partitions) if p not in refs]
    if missing:
        raise CorruptIndex(f"partition set {set_id} has no index for partitions {missing}")
    tree = None
    if row.placement == "dkdt":
        assert row.top_tree_path is not None and row.top_tree_sha256 is not None
        tree = toptree.load(data_dir / row.top_tree_path, row.top_tree_sha256)
    return OpenSet(row, refs, tree)


def prefer_owner(executor: Executor) -> Callable[[Any], Sequence[str]] | None:
    """Rendezvous owner of each index among the current workers (None: the local pool)."""
    workers = executor.workers()
    if not workers:
        return None
    names = sorted(workers)
    return lambda job: [workers[owner(job.ref.placement_key, names)]]  # any job with a .ref


def search_visits(
    executor: Executor,
    site: Site,
    refs: dict[int, parts.IndexRef],
    desc: np.ndarray,
    visits: Visits,
    k: int,
    cpu_s: list[float] | None = None,
) -> Neighbours:
    """Search every visited partition on the executor and merge into the best k (each
    search's CPU seconds appended to ``cpu_s``)."""
    jobs = []
    for p in visits.partitions():
        q_idx, checks = visits.for_partition(p)
        jobs.append(SearchJob(refs[p], q_idx, np.ascontiguousarray(desc[q_idx]), checks))
    hits = list(
        executor.map(
            search_index, jobs, site, k, label=lambda j: j.ref.label, prefer=prefer_owner(executor)
        )
    )
    if cpu_s is not None:
        cpu_s.extend(h.cpu_s for h in hits)
    return merge(visits.n_query, k, hits)


def search_cells(
    executor: Executor,
    site: Site,
    refs: list[parts.IndexRef],
    desc: np.ndarray,
    k: int,
    checks: int | None = None,
) -> dict[int, PartitionHits]:
    """The cells placement: each cell's k neighbours of every query feature, searched on
    the worker that owns the cell (rendezvous hashing), keyed by cell id (refs from
    :func:`cell_refs`). ``row_idx`` is the row within the cell's index: the ``db_key`` that
    ``match.correspondences`` wants, as ``match_cell`` passes it. ``checks`` None: each
    index's own budget (``folder.default_checks``), as ``match_cell`` searches."""
    every = np.arange(len(desc), dtype=np.int64)
    jobs = [SearchJob(ref, every, desc, _budget(ref, checks, len(desc))) for ref in refs]
    hits = executor.map(
        search_index, jobs, site, k, label=lambda j: j.ref.label, prefer=prefer_owner(executor)
    )
    return {hit.partition: hit for hit in hits}


def _budget(ref: parts.IndexRef, checks: int | None, n: int) -> np.ndarray:
    if checks is None:
        checks = default_checks(ref.manifest) if ref.manifest is not None else 1
    return np.full(n, checks, dtype=np.int32)


def cell_refs(engine: Engine, cell_ids: list[int]) -> list[parts.IndexRef]:
    """The cells' indexes in service, as refs a worker can load (``number`` = cell id)."""
    from geolocate.index.build import index_rows

    with engine.connect() as conn:
        rows = index_rows(conn, cell_ids)
    missing = sorted(set(cell_ids) - set(rows))
    if missing:
        raise NotReady(f"cells {missing} have no index yet: run `geolocate index build`")
    return [
        parts.IndexRef("cell", c, c, rows[c].path, rows[c].manifest, rows[c].manifest.n_features)
        for c in cell_ids
    ]
