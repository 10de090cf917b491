"""The query beside its best match with the RANSAC inlier correspondences (the paper's Fig. 8).

Only inliers are drawn (the pairs a verified match keeps), at most ``max_lines`` of them;
a band above the pictures says what is shown, and each picture is labelled with its file
name (the match also with its distance from the truth, when the truth is known).
"""

from pathlib import Path

import cv2
import numpy as np

from geolocate.errors import ConfigError
from geolocate.features.image import load_gray
from geolocate.query.match import ImageMatch

FONT = cv2.FONT_HERSHEY_SIMPLEX
TEXT_WIDTH_PX = 1100  # text is sized as if the drawing were this wide: legible when shrunk


def save_matches(
    query_photo: Path,
    query_xy: np.ndarray,
    db_photo: Path,
    match: ImageMatch,
    out: Path,
    max_side: int,
    max_lines: int = 200,
    truth_m: float | None = None,
    truth: str = "the truth",
) -> Path:
    """Write a PNG: query left, database image right, one line per inlier (up to max_lines).

    ``truth_m``: the match's distance from the query's true position (called ``truth`` in
    the label), when known. Both
    photos are decoded exactly as for feature extraction, so keypoints line up.
    """
    pairs = np.concatenate([query_xy[match.query_idx], match.db_xy], axis=1)
    title = f"best match: {match.inliers} RANSAC inliers of {match.votes} votes"
    return draw_pairs(query_photo, db_photo, pairs, title, out, max_side, max_lines,
                      match_label=match_label(db_photo, 1, truth_m, truth))  # fmt: skip


def match_label(db_photo: Path, rank: int, truth_m: float | None, truth: str = "the truth") -> str:
    far = "" if truth_m is None else f", {truth_m:,.0f} m from {truth}"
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
    height, width = max(left.shape[0], right.shape[0]), left.shape[1] + right.shape[1]
    scale = max(1.0, width / TEXT_WIDTH_PX)
    band = round(44 * scale)  # the title band above the pictures
    canvas = np.full((band + height, width, 3), 255, np.uint8)
    canvas[band : band + left.shape[0], : left.shape[1]] = left
    canvas[band : band + right.shape[0], left.shape[1] :] = right
    pairs = np.asarray(pairs, dtype=float).reshape(-1, 4)
    step = max(1, -(-len(pairs) // max_lines))  # ceil: at most max_lines
    drawn = pairs[::step]
    rng = np.random.default_rng(0)  # stable colours
    for qx, qy, dx, dy in drawn:
        colour = tuple(int(c) for c in rng.integers(64, 256, 3))
        a = (round(qx), round(qy) + band)
        b = (round(dx) + left.shape[1], round(dy) + band)
        cv2.line(canvas, a, b, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 3, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, b, 3, colour, 1, cv2.LINE_AA)
    shown = f" ({len(drawn)} drawn)" if len(drawn) < len(pairs) else ""
    cv2.putText(canvas, title + shown, (round(10 * scale), round(31 * scale)), FONT,
                0.75 * scale, (30, 30, 30), round(2 * scale), cv2.LINE_AA)  # fmt: skip
    _label(canvas, f"query: {query_photo.name}", 0, band + left.shape[0], scale)
    label = match_label or f"match: {db_photo.name}"
    _label(canvas, label, left.shape[1], band + right.shape[0], scale)
    ok, png = cv2.imencode(".png", canvas)  # PNG whatever the name ends in (imwrite guesses)
    assert ok, "OpenCV could not encode a PNG"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png.tobytes())
    except OSError as exc:
        raise ConfigError(
            f"cannot write the drawing {out}: {exc.strerror or exc}; choose a writable file or "
            "folder"
        ) from None
    return out


def _label(canvas: np.ndarray, text: str, x: int, bottom: int, scale: float) -> None:
    """White text on a dark box in the bottom-left corner of a picture."""
    size, thick, pad = 0.65 * scale, max(1, round(1.5 * scale)), round(6 * scale)
    (w, h), base = cv2.getTextSize(text, FONT, size, thick)
    top = bottom - h - base - 2 * pad
    cv2.rectangle(canvas, (x, top), (x + w + 2 * pad, bottom), (20, 20, 20), -1)
    cv2.putText(canvas, text, (x + pad, bottom - base - pad), FONT, size, (255, 255, 255),
                thick, cv2.LINE_AA)  # fmt: skip
