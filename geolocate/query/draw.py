"""The query beside its best match with the inlier correspondences (the paper's Fig. 8)."""

from pathlib import Path

import cv2
import numpy as np

from geolocate.features.image import load_gray
from geolocate.query.match import ImageMatch


def save_matches(
    query_photo: Path,
    query_xy: np.ndarray,
    db_photo: Path,
    match: ImageMatch,
    out: Path,
    max_side: int,
    max_lines: int = 200,
) -> Path:
    """Write a PNG: query left, database image right, one line per inlier (up to max_lines).

    Both photos are decoded exactly as for feature extraction, so keypoints line up.
    """
    pairs = np.concatenate([query_xy[match.query_idx], match.db_xy], axis=1)
    label = f"{match.inliers} inliers / {match.votes} votes"
    return draw_pairs(query_photo, db_photo, pairs, label, out, max_side, max_lines)


def draw_pairs(
    query_photo: Path,
    db_photo: Path,
    pairs: np.ndarray,
    label: str,
    out: Path,
    max_side: int,
    max_lines: int = 200,
) -> Path:
    """The drawing of :func:`save_matches` from keypoint pairs (rows qx, qy, dx, dy).

    Evaluation runs store the top result's pairs, so a report draws them without querying.
    """
    left = cv2.cvtColor(load_gray(query_photo, max_side).gray, cv2.COLOR_GRAY2BGR)
    right = cv2.cvtColor(load_gray(db_photo, max_side).gray, cv2.COLOR_GRAY2BGR)
    height = max(left.shape[0], right.shape[0])
    canvas = np.zeros((height, left.shape[1] + right.shape[1], 3), np.uint8)
    canvas[: left.shape[0], : left.shape[1]] = left
    canvas[: right.shape[0], left.shape[1] :] = right
    rng = np.random.default_rng(0)  # stable colours
    step = max(1, len(pairs) // max_lines)
    for qx, qy, dx, dy in np.asarray(pairs, dtype=float).reshape(-1, 4)[::step]:
        colour = tuple(int(c) for c in rng.integers(64, 256, 3))
        a = (round(qx), round(qy))
        b = (round(dx) + left.shape[1], round(dy))
        cv2.line(canvas, a, b, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 3, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, b, 3, colour, 1, cv2.LINE_AA)
    cv2.putText(canvas, label, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 255, 255), 2)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), canvas):
        raise OSError(f"cannot write {out}")
    return out
