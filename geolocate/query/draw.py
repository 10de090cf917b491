"""The query beside its best match with the RANSAC inlier correspondences (the paper's Fig. 8).

Only inliers are drawn (the pairs a verified match keeps), at most ``max_lines`` of them;
a band above the pictures says what is shown, and each picture is labelled with its file
name (the match also with its distance from the truth, when the truth is known).
"""

from pathlib import Path

import cv2
import numpy as np

from geolocate.features.image import load_gray
from geolocate.query.match import ImageMatch

BAND = 44  # px of the title band above the pictures
FONT = cv2.FONT_HERSHEY_SIMPLEX


def save_matches(
    query_photo: Path,
    query_xy: np.ndarray,
    db_photo: Path,
    match: ImageMatch,
    out: Path,
    max_side: int,
    max_lines: int = 200,
    truth_m: float | None = None,
) -> Path:
    """Write a PNG: query left, database image right, one line per inlier (up to max_lines).

    ``truth_m``: the match's distance from the query's true position, when known. Both
    photos are decoded exactly as for feature extraction, so keypoints line up.
    """
    pairs = np.concatenate([query_xy[match.query_idx], match.db_xy], axis=1)
    title = f"best match: {match.inliers} RANSAC inliers of {match.votes} votes"
    return draw_pairs(query_photo, db_photo, pairs, title, out, max_side, max_lines,
                      match_label=match_label(db_photo, 1, truth_m))  # fmt: skip


def match_label(db_photo: Path, rank: int, truth_m: float | None) -> str:
    far = "" if truth_m is None else f", {truth_m:,.0f} m from the truth"
    return f"match #{rank}: {db_photo.name}{far}"


def draw_pairs(
    query_photo: Path,
    db_photo: Path,
    pairs: np.ndarray,
    title: str,
    out: Path,
    max_side: int,
    max_lines: int = 200,
    match_label: str | None = None,
) -> Path:
    """The drawing of :func:`save_matches` from keypoint pairs (rows qx, qy, dx, dy).

    Evaluation runs store the top result's inlier pairs, so a report draws them without
    querying.
    """
    left = cv2.cvtColor(load_gray(query_photo, max_side).gray, cv2.COLOR_GRAY2BGR)
    right = cv2.cvtColor(load_gray(db_photo, max_side).gray, cv2.COLOR_GRAY2BGR)
    height = max(left.shape[0], right.shape[0])
    canvas = np.full((BAND + height, left.shape[1] + right.shape[1], 3), 255, np.uint8)
    canvas[BAND : BAND + left.shape[0], : left.shape[1]] = left
    canvas[BAND : BAND + right.shape[0], left.shape[1] :] = right
    pairs = np.asarray(pairs, dtype=float).reshape(-1, 4)
    step = max(1, -(-len(pairs) // max_lines))  # ceil: at most max_lines
    drawn = pairs[::step]
    rng = np.random.default_rng(0)  # stable colours
    for qx, qy, dx, dy in drawn:
        colour = tuple(int(c) for c in rng.integers(64, 256, 3))
        a = (round(qx), round(qy) + BAND)
        b = (round(dx) + left.shape[1], round(dy) + BAND)
        cv2.line(canvas, a, b, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 3, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, b, 3, colour, 1, cv2.LINE_AA)
    shown = f" ({len(drawn)} drawn)" if len(drawn) < len(pairs) else ""
    cv2.putText(canvas, title + shown, (10, 30), FONT, 0.75, (30, 30, 30), 2, cv2.LINE_AA)
    _label(canvas, f"query: {query_photo.name}", 0, BAND + left.shape[0])
    _label(canvas, match_label or f"match: {db_photo.name}", left.shape[1], BAND + right.shape[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), canvas):
        raise OSError(f"cannot write {out}")
    return out


def _label(canvas: np.ndarray, text: str, x: int, bottom: int) -> None:
    """White text on a dark box in the bottom-left corner of a picture."""
    (w, h), base = cv2.getTextSize(text, FONT, 0.6, 1)
    top = bottom - h - base - 10
    cv2.rectangle(canvas, (x, top), (x + w + 12, bottom), (20, 20, 20), -1)
    cv2.putText(canvas, text, (x + 6, bottom - base - 4), FONT, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip
