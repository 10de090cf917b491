"""Matching one query against one cell index: kNN votes, filters, fundamental-matrix RANSAC.

Section 2 of the cell paper: N=4 approximate neighbours per query feature, kept when the
(squared) L2 distance is under a threshold and the keypoint orientations differ by at most
0.2 rad; votes per database image; the best-voted images are verified by estimating a
fundamental matrix and counting its inliers.
"""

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
    checks: int = 128  # FLANN leaves visited per query feature: the backtracking budget
    max_dist_sq: float = DEFAULT_MAX_DIST_SQ
    max_rotation: float = 0.2  # radians
    verify_top: int = 20  # best-voted images per cell that get RANSAC
    min_matches: int = 8  # fewer correspondences cannot fix a fundamental matrix
    ransac_px: float = 1.5
    ransac_confidence: float = 0.999
    ransac_iterations: int = 2000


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


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def match_cell(
    index: LoadedIndex, query: np.ndarray, params: MatchParams
) -> tuple[list[ImageMatch], CellStats]:
    """Match query features (FEATURE_DTYPE) against one index; verified images, best first."""
    if len(query) == 0 or len(index) == 0:
        return [], CellStats(0, 0, 0, 0)
    nn, dist = index.search(query["desc"], params.k, params.checks)
    q_idx = np.repeat(np.arange(len(query)), nn.shape[1])
    rows = nn.ravel()
    keep = dist.ravel() <= params.max_dist_sq
    after_distance = int(keep.sum())
    q_idx, rows, d = q_idx[keep], rows[keep], dist.ravel()[keep]
    db = index.rows[rows]
    turn = np.abs(wrap_angle(query["angle"][q_idx] - db["angle"]))
    keep = turn <= params.max_rotation
    q_idx, rows, d, db = q_idx[keep], rows[keep], d[keep], db[keep]
    stats = CellStats(nn.size, after_distance, int(keep.sum()), 0)
    if len(rows) == 0:
        return [], stats

    image_ids = db["image_id"]
    ids, votes = np.unique(image_ids, return_counts=True)
    order = np.lexsort((ids, -votes))  # most votes first, ties by id: deterministic
    candidates = [
        (int(ids[i]), int(votes[i]))
        for i in order[: params.verify_top]
        if votes[i] >= params.min_matches
    ]
    results = []
    for image_id, n_votes in candidates:
        sel = np.flatnonzero(image_ids == image_id)
        sel = _one_to_one(q_idx[sel], rows[sel], d[sel], sel)
        inliers = _fundamental_inliers(query, db, q_idx, sel, params)
        results.append(
            ImageMatch(
                image_id=image_id,
                votes=n_votes,
                inliers=int(inliers.sum()),
                query_idx=q_idx[sel][inliers],
                db_xy=np.stack([db["x"][sel][inliers], db["y"][sel][inliers]], axis=1),
            )
        )
    results.sort(key=lambda m: (-m.inliers, -m.votes, m.image_id))
    return results, CellStats(
        stats.correspondences, stats.after_distance, stats.after_rotation, len(candidates)
    )


def _one_to_one(q_idx: np.ndarray, rows: np.ndarray, d: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """Keep, per query feature and per database feature, only the closest pairing."""
    order = np.argsort(d, kind="stable")
    _, first_q = np.unique(q_idx[order], return_index=True)
    kept = order[first_q]
    _, first_r = np.unique(rows[kept], return_index=True)
    return np.sort(sel[kept[first_r]])


def _fundamental_inliers(
    query: np.ndarray, db: np.ndarray, q_idx: np.ndarray, sel: np.ndarray, params: MatchParams
) -> np.ndarray:
    if len(sel) < params.min_matches:
        return np.zeros(len(sel), dtype=bool)
    pq = np.stack([query["x"][q_idx[sel]], query["y"][q_idx[sel]]], axis=1).astype(np.float32)
    pd = np.stack([db["x"][sel], db["y"][sel]], axis=1).astype(np.float32)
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
