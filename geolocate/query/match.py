"""Matching one query against database features: kNN votes, filters, fundamental-matrix RANSAC.

Section 2 of the cell paper: N=4 approximate neighbours per query feature, kept when the
(squared) L2 distance is under a threshold and the keypoint orientations differ by at most
0.2 rad; votes per database image; the best-voted images are verified by estimating a
fundamental matrix and counting its inliers.

The rotation test assumes upright photos (street level). For a collection that is not
upright (nadir drone photos, phones held any way) it is relative to each pair: a
correspondence is kept when its rotation lies within 0.2 rad of the dominant rotation of
its query-database image pair (the mode of the pair's rotation histogram).

The steps are separate functions so that any neighbour search can feed them: a cell's
FLANN index (:func:`match_cell`), or the merged neighbours of several kd-tree partitions
(IKdt/DKdt, :mod:`geolocate.distributed`):

    neighbours (rows, distances) → :func:`correspondences` → :func:`candidates` → :func:`verify`
"""

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from geolocate.index.flann import LoadedIndex

# Calibrated on ../shared/data/lund: 95% of F-matrix inliers between photos <15 m apart lie
# under 64,000, while the nearest neighbour of a feature of an unrelated photo has a
# median of 100,000 (OpenCV SIFT descriptors have norm ~512, FLANN reports squared L2).
DEFAULT_MAX_DIST_SQ = 70_000.0


@dataclass(frozen=True)
class MatchParams:
    k: int = 4  # neighbours per query feature (the paper's N)
    # FLANN leaves visited per query feature, the backtracking budget; None: each index's
    # own (128 at 4 trees, 192 at 2: LoadedIndex.default_checks)
    checks: int | None = None
    max_dist_sq: float = DEFAULT_MAX_DIST_SQ
    max_rotation: float = 0.2  # radians
    verify_top: int = 20  # best-voted images per cell that get RANSAC
    min_matches: int = 8  # fewer correspondences cannot fix a fundamental matrix
    ransac_px: float = 1.5
    ransac_confidence: float = 0.999
    ransac_iterations: int = 2000
    # With a coarse index (geolocate.index.coarse) and at least its MIN_CELLS cells to
    # search: search only the cells holding its best ``preselect`` images; 0: every cell.
    preselect: int = 10
    # Photos upright: the rotation filter is absolute; False: relative to each image pair's
    # dominant rotation; None: as the collection is set (the query reads it).
    upright: bool | None = None


@dataclass(frozen=True)
class ImageMatch:
    image_id: int
    votes: int  # correspondences that survived the distance and rotation filters
    inliers: int  # of those, consistent with the estimated fundamental matrix
    query_idx: np.ndarray  # query feature of each inlier (for drawing)
    db_xy: np.ndarray  # database keypoint of each inlier


@dataclass(frozen=True)
class CellStats:
    correspondences: int  # k per query feature, before filters
    after_distance: int
    after_rotation: int
    candidates: int  # images verified


@dataclass(frozen=True)
class Correspondences:
    """Query-to-database feature pairs that passed the distance and rotation filters.

    ``db_key`` identifies the database feature uniquely within one search (a row of the
    index, or a (partition, row) pair folded into one integer), for the one-to-one rule.
    """

    q_idx: np.ndarray  # int64: query feature
    db_key: np.ndarray  # int64: database feature
    dist: np.ndarray  # float32: squared L2
    db: np.ndarray  # ROW_DTYPE: image id and keypoint of the database feature

    def __len__(self) -> int:
        return len(self.q_idx)


ROTATION_BINS = 32  # of the rotation histogram per image pair: 0.196 rad each


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def dominant_rotation(turn: np.ndarray, image_ids: np.ndarray, within: float) -> np.ndarray:
    """For each correspondence, the dominant rotation of its image pair (radians).

    The mode of the pair's rotation histogram (each bin counted with its two neighbours,
    so a peak that straddles a bin edge still wins; ties to the lowest bin), refined to
    the circular mean of the pair's rotations within ``within`` of it.
    """
    if len(turn) == 0:
        return turn
    _, pair = np.unique(image_ids, return_inverse=True)
    n_pairs, width = int(pair.max()) + 1, 2 * np.pi / ROTATION_BINS
    bins = ((turn + np.pi) / width).astype(np.int64) % ROTATION_BINS
    hist = np.zeros((n_pairs, ROTATION_BINS), np.int64)
    np.add.at(hist, (pair, bins), 1)
    smooth = hist + np.roll(hist, 1, axis=1) + np.roll(hist, -1, axis=1)
    mode = (np.argmax(smooth, axis=1) + 0.5) * width - np.pi
    near = np.abs(wrap_angle(turn - mode[pair])) <= within
    sin = np.bincount(pair, np.sin(turn) * near, n_pairs)
    cos = np.bincount(pair, np.cos(turn) * near, n_pairs)
    refined = np.where((sin == 0) & (cos == 0), mode, np.arctan2(sin, cos))
    return refined[pair]


def correspondences(
    query: np.ndarray,
    db_rows: np.ndarray,
    db_key: np.ndarray,
    dist: np.ndarray,
    params: MatchParams,
) -> tuple[Correspondences, CellStats]:
    """Filter neighbours by distance, then by rotation (absolute, or relative to each
    image pair's dominant rotation when ``params.upright`` is False).

    ``db_rows``, ``db_key`` and ``dist`` have shape (n_query, k): the k neighbours of each
    query feature (ROW_DTYPE records, unique database keys, squared distances). A row
    whose ``db_key`` is negative is no neighbour (a partition held fewer than k).
    """
    q_idx = np.repeat(np.arange(len(query)), db_rows.shape[1])
    keys, d, rows = db_key.ravel(), dist.ravel(), db_rows.ravel()
    keep = (d <= params.max_dist_sq) & (keys >= 0)
    after_distance = int(keep.sum())
    q_idx, keys, d, rows = q_idx[keep], keys[keep], d[keep], rows[keep]
    turn = wrap_angle(query["angle"][q_idx] - rows["angle"])
    if params.upright is False:
        turn = wrap_angle(turn - dominant_rotation(turn, rows["image_id"], params.max_rotation))
    keep = np.abs(turn) <= params.max_rotation
    found = Correspondences(q_idx[keep], keys[keep], d[keep], rows[keep])
    return found, CellStats(db_key.size, after_distance, len(found), 0)


def candidates(corr: Correspondences, params: MatchParams) -> list[tuple[int, int]]:
    """(image id, votes) of the ``verify_top`` best-voted images with enough votes."""
    if len(corr) == 0:
        return []
    ids, votes = np.unique(corr.db["image_id"], return_counts=True)
    order = np.lexsort((ids, -votes))  # most votes first, ties by id: deterministic
    return [
        (int(ids[i]), int(votes[i]))
        for i in order[: params.verify_top]
        if votes[i] >= params.min_matches
    ]


def verify(
    query: np.ndarray, corr: Correspondences, chosen: list[tuple[int, int]], params: MatchParams
) -> list[ImageMatch]:
    """Fundamental-matrix RANSAC on each chosen image's correspondences; best first."""
    image_ids = corr.db["image_id"]
    results = []
    for image_id, n_votes in chosen:
        sel = np.flatnonzero(image_ids == image_id)
        sel = _one_to_one(corr.q_idx[sel], corr.db_key[sel], corr.dist[sel], sel)
        inliers = _fundamental_inliers(query, corr, sel, params)
        kept = sel[inliers]
        results.append(
            ImageMatch(
                image_id=image_id,
                votes=n_votes,
                inliers=int(inliers.sum()),
                query_idx=corr.q_idx[kept],
                db_xy=np.stack([corr.db["x"][kept], corr.db["y"][kept]], axis=1),
            )
        )
    results.sort(key=lambda m: (-m.inliers, -m.votes, m.image_id))
    return results


@dataclass(frozen=True)
class CellVotes:
    """One cell searched: its filtered correspondences and its best-voted images."""

    corr: Correspondences
    candidates: list[tuple[int, int]]  # (image id, votes), most votes first
    stats: CellStats


# k nearest neighbours of descriptors with a budget: row indices and squared distances
# (LoadedIndex.search, or the same split over threads).
Knn = Callable[[np.ndarray, int, int | None], tuple[np.ndarray, np.ndarray]]


def search_cell(
    index: LoadedIndex,
    query: np.ndarray,
    params: MatchParams,
    exclude: frozenset[int] = frozenset(),
    knn: Knn | None = None,
) -> CellVotes:
    """kNN, the distance and rotation filters, and the votes of one cell (no RANSAC yet).

    Database images in ``exclude`` are no neighbours (before the filters and the votes),
    so they can be no candidate and take no candidate's place (the calibration's
    leave-one-out). ``knn`` searches the index (default: ``index.search``).
    """
    knn = knn or index.search
    if len(query) == 0 or len(index) == 0:
        empty = np.zeros(0, dtype=np.int64)
        nothing = Correspondences(empty, empty, np.zeros(0, np.float32), index.rows[:0])
        return CellVotes(nothing, [], CellStats(0, 0, 0, 0))
    if not exclude:
        nn, dist = knn(query["desc"], params.k, params.checks)
        keys = nn.astype(np.int64)
    else:
        # A database photo queried against its own index finds its own features first:
        # one more neighbour each, and the first k that are not excluded are kept, so
        # the others get the k neighbours a new photo's features would.
        nn, dist = knn(query["desc"], params.k + 1, params.checks)
        keys = nn.astype(np.int64)
        ids = np.fromiter(exclude, dtype=np.int64)
        ok = (keys >= 0) & ~np.isin(index.rows["image_id"][np.maximum(nn, 0)], ids)
        ok &= np.cumsum(ok, axis=1) <= params.k
        keys = np.where(ok, keys, -1)
    corr, stats = correspondences(query, index.rows[np.maximum(nn, 0)], keys, dist, params)
    return CellVotes(corr, candidates(corr, params), stats)


def match_cell(
    index: LoadedIndex, query: np.ndarray, params: MatchParams
) -> tuple[list[ImageMatch], CellStats]:
    """Match query features (FEATURE_DTYPE) against one index; verified images, best first
    (the paper's order: each cell verifies its own candidates)."""
    found = search_cell(index, query, params)
    results = verify(query, found.corr, found.candidates, params)
    s = found.stats
    return results, CellStats(s.correspondences, s.after_distance, s.after_rotation, len(results))


def _one_to_one(q_idx: np.ndarray, keys: np.ndarray, d: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """Keep, per query feature and per database feature, only the closest pairing."""
    order = np.argsort(d, kind="stable")
    _, first_q = np.unique(q_idx[order], return_index=True)
    kept = order[first_q]
    _, first_r = np.unique(keys[kept], return_index=True)
    return np.sort(sel[kept[first_r]])


def _fundamental_inliers(
    query: np.ndarray, corr: Correspondences, sel: np.ndarray, params: MatchParams
) -> np.ndarray:
    if len(sel) < params.min_matches:
        return np.zeros(len(sel), dtype=bool)
    q = corr.q_idx[sel]
    pq = np.stack([query["x"][q], query["y"][q]], axis=1).astype(np.float32)
    pd = np.stack([corr.db["x"][sel], corr.db["y"][sel]], axis=1).astype(np.float32)
    try:
        _, mask = cv2.findFundamentalMat(
            pq,
            pd,
            cv2.USAC_MAGSAC,
            params.ransac_px,
            params.ransac_confidence,
            params.ransac_iterations,
        )
    except cv2.error:  # USAC asserts on degenerate samples (e.g. all points on a line)
        mask = None
    if mask is None:
        return np.zeros(len(sel), dtype=bool)
    return mask.ravel().astype(bool)
