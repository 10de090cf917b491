"""Searching partitioned indexes (IKdt, DKdt): who visits what, with which budget, and merging.

The kd-tree paper (Section 4) fixes the backtracking budget B per query feature and shares it
among the kd-trees the feature visits: IKdt sends every feature to all M partitions with
B/M checks each; DKdt sends it to the L leaves its top tree reaches within S_t, B/L each.
B is split into integers that add up to B exactly (the first B mod L visits get one more);
a visit whose share is 0 (B < L) is not made. Each partition returns its k nearest rows;
the neighbours of one feature from all its partitions merge by distance into the best k.

Everything here is pure numpy over loaded indexes, so it runs the same in one process and
on Dask workers (:mod:`geolocate.distributed.tasks`). The merged :class:`Neighbours` feed
``geolocate.query.match.correspondences`` unchanged.
"""

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from geolocate.distributed.toptree import TopTree, route
from geolocate.index.flann import ROW_DTYPE, LoadedIndex

ROW_BITS = 40  # db_key = partition << 40 | row: unique per (partition, row) up to 1e12 rows


@dataclass(frozen=True)
class Visits:
    """The (query feature, partition, checks) triples of one query, sorted by feature."""

    q_idx: np.ndarray  # int64
    partition: np.ndarray  # int32
    checks: np.ndarray  # int32, >= 1
    n_query: int
    n_partitions: int

    def for_partition(self, partition: int) -> tuple[np.ndarray, np.ndarray]:
        """(query features, their checks) that visit ``partition``."""
        sel = self.partition == partition
        return self.q_idx[sel], self.checks[sel]

    def partitions(self) -> list[int]:
        """The partitions visited at least once."""
        return [int(p) for p in np.unique(self.partition)]

    def leaves_per_feature(self) -> np.ndarray:
        """How many partitions each query feature visits (0 for none)."""
        return np.bincount(self.q_idx, minlength=self.n_query)

    @property
    def feature_copies(self) -> int:
        """Query descriptors sent out: one per visit (what the paper's Fig. 7 charges)."""
        return len(self.q_idx)


def split_budget(budget: int, q_idx: np.ndarray) -> np.ndarray:
    """Checks of each visit, for visits sorted by feature: B/L each, adding up to B."""
    if len(q_idx) == 0:
        return np.zeros(0, dtype=np.int32)
    starts = np.flatnonzero(np.r_[True, q_idx[1:] != q_idx[:-1]])
    counts = np.diff(np.r_[starts, len(q_idx)])
    per = np.repeat(counts, counts)
    rank = np.arange(len(q_idx)) - np.repeat(starts, counts)
    return (budget // per + (rank < budget % per)).astype(np.int32)


def _visits(q_idx: np.ndarray, part: np.ndarray, budget: int, n: int, m: int) -> Visits:
    if budget < 1:
        raise ValueError(f"the budget B must be at least 1, not {budget}")
    checks = split_budget(budget, q_idx)
    keep = checks > 0
    return Visits(q_idx[keep], part[keep].astype(np.int32), checks[keep], n, m)


def ikdt_visits(n_query: int, n_partitions: int, budget: int) -> Visits:
    """IKdt: every feature to every partition, B/M checks each."""
    q_idx = np.repeat(np.arange(n_query, dtype=np.int64), n_partitions)
    part = np.tile(np.arange(n_partitions, dtype=np.int32), n_query)
    return _visits(q_idx, part, budget, n_query, n_partitions)


def dkdt_visits(tree: TopTree, desc: np.ndarray, st: float, budget: int) -> Visits:
    """DKdt: every feature to the leaves within S_t of its path, B/L checks each."""
    q_idx, leaves = route(tree, desc, st)
    return _visits(q_idx, leaves, budget, len(desc), tree.n_leaves)


@dataclass(frozen=True)
class PartitionHits:
    """The k nearest rows of one partition for the query features that visited it.

    Small and picklable: what a worker sends back (never the index itself).
    """

    partition: int
    q_idx: np.ndarray  # int64 (n,)
    row_idx: np.ndarray  # int64 (n, k): row within the partition, -1 where none
    dist: np.ndarray  # float32 (n, k): squared L2, inf where none
    rows: np.ndarray  # ROW_DTYPE (n, k): image id and keypoint of each row
    cpu_s: float = 0.0  # CPU seconds the search took where it ran (the paper's summed CPU)

    @property
    def nbytes(self) -> int:
        return int(self.q_idx.nbytes + self.row_idx.nbytes + self.dist.nbytes + self.rows.nbytes)


def search_partition(
    index: LoadedIndex,
    partition: int,
    desc: np.ndarray,
    q_idx: np.ndarray,
    checks: np.ndarray,
    k: int,
) -> PartitionHits:
    """Search ``desc[q_idx]`` in one partition, each feature with its own checks.

    pyflann takes one ``checks`` per call, so features are grouped by their budget.
    """
    n = len(q_idx)
    row_idx = np.full((n, k), -1, dtype=np.int64)
    dist = np.full((n, k), np.inf, dtype=np.float32)
    for c in np.unique(checks):
        sel = np.flatnonzero(checks == c)
        nn, d = index.search(desc[q_idx[sel]], k, int(c))
        row_idx[sel, : nn.shape[1]] = nn
        dist[sel, : nn.shape[1]] = d
    rows = np.zeros((n, k), dtype=ROW_DTYPE)
    found = row_idx >= 0
    rows[found] = index.rows[row_idx[found]]
    return PartitionHits(partition, q_idx.astype(np.int64), row_idx, dist, rows)


@dataclass(frozen=True)
class Neighbours:
    """Merged neighbours of every query feature: the input of ``match.correspondences``."""

    rows: np.ndarray  # ROW_DTYPE (n, k)
    db_key: np.ndarray  # int64 (n, k): partition << 40 | row, -1 where none
    dist: np.ndarray  # float32 (n, k)


def db_key(partition: int | np.ndarray, row: np.ndarray) -> np.ndarray:
    return (np.asarray(partition, dtype=np.int64) << ROW_BITS) | row.astype(np.int64)


def merge(n_query: int, k: int, hits: Iterable[PartitionHits]) -> Neighbours:
    """The best k neighbours of each query feature over all partitions, nearest first.

    Ties in distance go to the smaller (partition, row) key, so the result does not
    depend on the order in which partitions answered.
    """
    parts = [h for h in hits if len(h.q_idx)]
    rows = np.zeros((n_query, k), dtype=ROW_DTYPE)
    keys = np.full((n_query, k), -1, dtype=np.int64)
    dist = np.full((n_query, k), np.inf, dtype=np.float32)
    if not parts:
        return Neighbours(rows, keys, dist)
    q = np.concatenate([np.repeat(h.q_idx, h.row_idx.shape[1]) for h in parts])
    key = np.concatenate(
        [np.where(h.row_idx >= 0, db_key(h.partition, h.row_idx), -1).ravel() for h in parts]
    )
    d = np.concatenate([h.dist.ravel() for h in parts])
    r = np.concatenate([h.rows.ravel() for h in parts])
    real = key >= 0
    q, key, d, r = q[real], key[real], d[real], r[real]
    order = np.lexsort((key, d, q))
    q, key, d, r = q[order], key[order], d[order], r[order]
    starts = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
    rank = np.arange(len(q)) - np.repeat(starts, np.diff(np.r_[starts, len(q)]))
    keep = rank < k
    q, rank = q[keep], rank[keep]
    rows[q, rank] = r[keep]
    keys[q, rank] = key[keep]
    dist[q, rank] = d[keep]
    return Neighbours(rows, keys, dist)


def search_all(
    indexes: Mapping[int, LoadedIndex], desc: np.ndarray, visits: Visits, k: int
) -> Neighbours:
    """Search every visited partition in this process and merge (the reference path)."""
    hits = []
    for p in visits.partitions():
        q_idx, checks = visits.for_partition(p)
        if p in indexes:
            hits.append(search_partition(indexes[p], p, desc, q_idx, checks, k))
    return merge(visits.n_query, k, hits)
