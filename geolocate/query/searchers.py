"""Where a query's features are searched: the seam between the query and the engines.

A searcher turns one query's features into votes (:class:`~geolocate.query.match.CellVotes`)
keyed by what it searched. Verification (F-RANSAC), pooling and the post-filter to the prior
then run in the querying process (the *root*) the same way for every searcher, so the
answers differ only where the neighbours do:

- :class:`LocalCells` — the first paper on one machine: each cell's index is loaded here
  (an LRU cache within the memory budget; a damaged one is rebuilt) and searched on the
  query's threads; cells that need more than the budget are loaded and searched in turns.
- :class:`ClusterCells` — the same cells on a Dask cluster: each cell is searched, and its
  neighbours filtered and voted, on the worker that owns it (rendezvous hashing over the
  current workers), where its index stays resident. Same indexes, same searches: the local
  answers exactly.
- :class:`Partitioned` — the kd-tree paper's IKdt and DKdt over a partition set: each query
  feature goes to all M partitions (IKdt) or to the leaves its top tree reaches within S_t
  (DKdt), the budget B shared by the indexes it visits; the neighbours merge into the best
  N per feature and are filtered and voted once, keyed :data:`PARTITIONS`.
"""

import time
from collections.abc import Callable
from contextlib import AbstractContextManager, ExitStack, closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Engine

from geolocate.distributed import partitions as parts
from geolocate.distributed.executor import Executor, open_executor
from geolocate.distributed.roots import OpenSet, cell_refs, open_set, prefer_owner, search_visits
from geolocate.distributed.site import Site, make_site
from geolocate.distributed.tasks import resident_index
from geolocate.errors import InvalidOption, NotReady
from geolocate.index import build as index_build
from geolocate.index import flann
from geolocate.index.cache import IndexCache, turns
from geolocate.index.flann import IndexParams
from geolocate.index.folder import CorruptIndex, LoadedIndex, Params, params_from_dict
from geolocate.query.match import (
    CellVotes,
    Knn,
    MatchParams,
    candidates,
    correspondences,
    search_cell,
)
from geolocate.workspace import Workspace

PARTITIONS = 0  # the key of a partition set's votes (cell ids start at 1)
# How a query fans work out over its threads (the Localizer's map).
Map = Callable[[Callable[[Any], Any], list[Any]], list[Any]]


@dataclass
class Traffic:
    """What one query cost the engine: the kd-tree paper's per-query measures."""

    feature_copies: int = 0  # query features sent to an index (a feature in L leaves: L)
    bytes_shipped: int = 0  # descriptor bytes sent to workers
    indexes: int = 0  # indexes searched
    cpu_s: float = 0.0  # CPU seconds of the searches, summed over where they ran
    mean_leaves: float = 0.0  # indexes visited per query feature
    load_s: float = 0.0  # wall seconds spent loading indexes here (the query's "load" stage)

    def plus(self, other: "Traffic", n_query: int) -> "Traffic":
        """Both searches of one query of ``n_query`` features (the coarse one and the cells)."""
        copies = self.feature_copies + other.feature_copies
        return Traffic(
            copies,
            self.bytes_shipped + other.bytes_shipped,
            self.indexes + other.indexes,
            self.cpu_s + other.cpu_s,
            copies / max(1, n_query),
            self.load_s + other.load_s,
        )


class Searcher(Protocol):
    params: MatchParams  # the filters every search applies

    def votes(
        self,
        query: np.ndarray,
        cells: list[int],
        notes: list[str],
        fan: Map,
        exclude: frozenset[int] = frozenset(),
    ) -> tuple[dict[int, CellVotes], Traffic]:
        """Votes of ``query`` (FEATURE_DTYPE) in ``cells`` (ignored by a partition set);
        images in ``exclude`` are no neighbours (the calibration's leave-one-out, local
        cells only)."""
        ...

    def retries(self) -> list[str]:
        """Searches re-run elsewhere because the worker holding them died."""
        ...

    def close(self) -> None: ...


@dataclass
class LocalCells:
    """Cells searched in this process; their indexes kept loaded within ``memory_budget``."""

    engine: Engine
    data_dir: Path
    url: str
    collection_id: int
    params: MatchParams
    memory_budget: int
    cache: IndexCache = field(init=False)

    def __post_init__(self) -> None:
        self.cache = IndexCache(self.memory_budget)

    def votes(
        self,
        query: np.ndarray,
        cells: list[int],
        notes: list[str],
        fan: Map,
        exclude: frozenset[int] = frozenset(),
    ) -> tuple[dict[int, CellVotes], Traffic]:
        if len(cells) == 1:  # one index (the coarse one, or a small prior's cell)
            t = time.perf_counter()
            with self._index(cells[0], notes) as index:
                load_s = time.perf_counter() - t
                started = time.process_time()  # the query's threads: fan runs the parts there
                found = search_cell(index, query, self.params, exclude, split_knn(index, fan))
                cpu_s = time.process_time() - started
            traffic = Traffic(len(query), 0, 1, cpu_s, 1.0, load_s)
            return {cells[0]: found}, traffic

        def search(item: tuple[int, LoadedIndex]) -> tuple[CellVotes, float]:
            started = time.thread_time()  # of the thread that searches: fan may use several
            found = search_cell(item[1], query, self.params, exclude)
            return found, time.thread_time() - started

        # Largest cells first: the threads then finish together instead of one of them
        # starting the largest cell last (a no-prior query's cells range 10x in size).
        size = self._file_bytes(cells)
        largest_first = sorted(cells, key=lambda c: -size[c])
        # In turns of at most the memory budget: each turn's indexes stay pinned (never
        # evicted) while its searches run, then make room for the next turn's.
        done: dict[int, tuple[CellVotes, float]] = {}
        load_s = 0.0
        for turn in turns(largest_first, size.__getitem__, self.memory_budget):
            with ExitStack() as pinned:
                t = time.perf_counter()
                indexes = [(c, pinned.enter_context(self._index(c, notes))) for c in turn]
                load_s += time.perf_counter() - t
                done.update(zip(turn, fan(search, indexes), strict=True))
        cpu = sum(c for _, c in done.values())
        n = len(query) * len(cells)
        traffic = Traffic(n, 0, len(cells), cpu, float(len(cells)), load_s)
        return {c: done[c][0] for c in cells}, traffic

    def _file_bytes(self, cells: list[int]) -> dict[int, int]:
        """Each cell's index size as recorded (0 if it has none: its load says why)."""
        with self.engine.connect() as conn:
            rows = index_build.index_rows(conn, cells)
        return {
            c: sum(int(f["bytes"]) for f in rows[c].manifest.files.values()) if c in rows else 0
            for c in cells
        }

    def retries(self) -> list[str]:
        return []

    def warm(self, cells: list[int], notes: list[str]) -> int:
        """Load (verified, a damaged one rebuilt) the indexes of ``cells`` into the cache,
        as far as the memory budget holds them; how many are resident."""
        for cell_id in cells:
            with self._index(cell_id, notes):
                pass  # loaded and released: it stays resident while the budget allows
        return len(self.cache)

    def _index(self, cell_id: int, notes: list[str]) -> AbstractContextManager[LoadedIndex]:
        """The cell's index, pinned in the cache while the block searches it."""

        def load() -> LoadedIndex:
            try:
                return index_build.load(self.engine, self.data_dir, cell_id)
            except CorruptIndex as exc:
                # Never use a damaged index: rebuild it from the feature store, then load.
                notes.append(f"cell {cell_id}: {exc}; rebuilt")
                with self.engine.connect() as conn:
                    row = index_build.index_rows(conn, [cell_id]).get(cell_id)
                params: Params = params_from_dict(row.params) if row else IndexParams()
                index_build.build_cell(
                    self.url, self.data_dir, self.collection_id, cell_id, "damaged", params
                )
                return index_build.load(self.engine, self.data_dir, cell_id)

        return self.cache.use(cell_id, load)

    def close(self) -> None:
        self.cache.clear()


SPLIT = 128  # query features per kNN part when one index is searched on the query's threads


def split_knn(index: LoadedIndex, fan: Map) -> Knn:
    """``index.search`` with the query's features split into parts searched on ``fan``'s
    threads: one index otherwise keeps one core busy. Each feature's search is its own, so
    the neighbours are those of one search of all."""

    def knn(desc: np.ndarray, k: int, checks: int | None) -> tuple[np.ndarray, np.ndarray]:
        starts = list(range(0, len(desc), SPLIT))
        if len(starts) < 2:
            return index.search(desc, k, checks)
        parts = fan(lambda at: index.search(desc[at : at + SPLIT], k, checks), starts)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    return knn


def _local_only(exclude: frozenset[int]) -> None:
    """Leaving photos out (calibration) is done by the local cells searcher only."""
    if exclude:
        raise InvalidOption(
            "placement", "a cluster or partition search", "leaves photos out only on local cells"
        )


@dataclass(frozen=True)
class CellJob:
    """One cell to search for one query on a worker (the query's features travel, the
    cell's index does not)."""

    ref: parts.IndexRef
    query: np.ndarray  # FEATURE_DTYPE


def vote_cell(job: CellJob, site: Site, params: MatchParams) -> tuple[int, CellVotes, float]:
    """A worker's part of the cells placement: kNN, filters and votes of one cell."""
    t = time.thread_time()
    with resident_index(job.ref, site) as index:
        found = search_cell(index, job.query, params)
    return job.ref.owner_id, found, time.thread_time() - t


@dataclass
class ClusterCells:
    """Cells searched on the executor's workers, each where it is resident."""

    executor: Executor
    site: Site
    engine: Engine
    params: MatchParams

    def votes(
        self,
        query: np.ndarray,
        cells: list[int],
        notes: list[str],
        fan: Map,
        exclude: frozenset[int] = frozenset(),
    ) -> tuple[dict[int, CellVotes], Traffic]:
        _local_only(exclude)
        refs = [r for r in cell_refs(self.engine, cells) if r.n_features > 0]
        jobs = [CellJob(ref, query) for ref in refs]
        done = self.executor.map(
            vote_cell,
            jobs,
            self.site,
            self.params,
            label=lambda j: j.ref.label,
            prefer=prefer_owner(self.executor),
        )
        found: dict[int, CellVotes] = {}
        cpu = 0.0
        for cell_id, cell_votes, cpu_s in done:
            found[cell_id] = cell_votes
            cpu += cpu_s
        shipped = len(jobs) * int(query.nbytes)
        traffic = Traffic(len(query) * len(jobs), shipped, len(jobs), cpu, float(len(jobs)))
        return {c: found[c] for c in cells if c in found}, traffic

    def retries(self) -> list[str]:
        return [str(r) for r in self.executor.retries]

    def close(self) -> None:
        pass


@dataclass
class Partitioned:
    """A partition set (IKdt or DKdt) searched on the executor with budget B (and S_t)."""

    executor: Executor
    site: Site
    opened: OpenSet
    params: MatchParams
    budget: int
    st: float

    def votes(
        self,
        query: np.ndarray,
        cells: list[int],
        notes: list[str],
        fan: Map,
        exclude: frozenset[int] = frozenset(),
    ) -> tuple[dict[int, CellVotes], Traffic]:
        _local_only(exclude)
        desc = np.ascontiguousarray(query["desc"])
        visits = self.opened.visits(desc, self.budget, self.st)
        cpu: list[float] = []
        merged = search_visits(
            self.executor, self.site, self.opened.refs, desc, visits, self.params.k, cpu
        )
        corr, stats = correspondences(query, merged.rows, merged.db_key, merged.dist, self.params)
        copies = len(visits.q_idx)
        traffic = Traffic(
            copies,
            copies * desc.shape[1],
            len(visits.partitions()),
            sum(cpu),
            copies / max(1, len(query)),
        )
        return {PARTITIONS: CellVotes(corr, candidates(corr, self.params), stats)}, traffic

    def retries(self) -> list[str]:
        return [str(r) for r in self.executor.retries]

    def close(self) -> None:
        pass


PLACEMENTS = ("cells", "ikdt", "dkdt")
DEFAULT_ST = 12.8  # descriptor units (0-255): the paper's 0.025 on unit-norm SIFT, times 512


@dataclass(frozen=True)
class SearchOptions:
    """Where a query searches: the placement, its engine and the kd-tree paper's knobs."""

    placement: str = "cells"  # cells | ikdt | dkdt
    scheduler: str | None = None  # None: this process (cells) or inline (ikdt/dkdt)
    leaves: int | None = None  # ikdt/dkdt: M of the partition set (None: the newest)
    budget: int | None = None  # B, checks per query feature shared by its visits
    st: float = DEFAULT_ST  # dkdt: S_t
    connect_timeout_s: float = 10.0  # a scheduler that does not answer (or is lost) by then
    worker_cache_bytes: int = 4096 << 20  # the index cache of workers without their own
    insecure: bool = False  # allow plain tcp:// to a scheduler on another host

    def answer_key(self) -> dict[str, object]:
        """What decides the answers (the engine and its timeouts and caches do not)."""
        return {"placement": self.placement, "leaves": self.leaves, "budget": self.budget,
                "st": self.st}  # fmt: skip


def open_searcher(
    ws: Workspace,
    collection_id: int,
    options: SearchOptions,
    params: MatchParams,
    memory_budget: int,
    stack: ExitStack,
) -> Searcher:
    """The searcher ``options`` asks for; an executor it opens is closed with ``stack``."""
    if options.placement not in PLACEMENTS:
        raise InvalidOption(
            "placement", options.placement, f"must be one of {', '.join(PLACEMENTS)}"
        )
    if options.placement == "cells" and options.scheduler is None:
        return stack.enter_context(
            closing(
                LocalCells(ws.engine, ws.data_dir, ws.url, collection_id, params, memory_budget)
            )
        )
    site = make_site(ws.data_dir, ws.url)
    executor = stack.enter_context(
        open_executor(
            options.scheduler,
            1,
            site,
            connect_timeout_s=options.connect_timeout_s,
            worker_cache_bytes=options.worker_cache_bytes,
            insecure=options.insecure,
        )
    )
    if options.placement == "cells":
        return ClusterCells(executor, site, ws.engine, params)
    with ws.engine.connect() as conn:
        row = parts.latest_ready(conn, collection_id, options.placement, options.leaves)
    if row is None:
        m = f" with {options.leaves} leaves" if options.leaves else ""
        raise NotReady(
            f"collection {ws.collection!r} has no {options.placement} partition set{m}",
            step="index build",
            collection=ws.collection,
        )
    # B: --budget, else --checks, else what the set's forests are searched at (128 at 4 trees)
    budget = next(
        b
        for b in (options.budget, params.checks, flann.default_checks(row.params))
        if b is not None
    )
    return Partitioned(
        executor, site, open_set(ws.engine, ws.data_dir, row.id), params, budget, options.st
    )
