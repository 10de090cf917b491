"""Pooling across cells, ranking, and the position estimate with its confidence.

An image found in several (overlapping) cells keeps its best score. Ranking is by RANSAC
inliers. A raw inlier count is a weak certainty: unrelated photos of repeated textures
(brick, crop rows) reach hundreds of inliers. So the confidence is the lead of the top
result over its best *rival* — the best result geographically inconsistent with it (further
than ``consistent_m``) — on the scale of chance agreement: 1 - exp(-(s_top - s_rival) /
inlier_scale). Two places scoring alike give ~0 however high the scores (the photo does
not tell them apart); a clear winner over no rival needs about 2 x ``inlier_scale``
inliers for 0.85. ``margin`` ((s_top - s_rival) / s_top) and ``strength`` (the same curve
on s_top alone) are reported beside it for diagnosis.

and the position is the inlier-weighted mean of the top result and the results that agree
with it (within ``consistent_m``).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from geolocate.catalogue.images import Place
from geolocate.query.match import ImageMatch


@dataclass(frozen=True)
class PoolParams:
    consistent_m: float = 100.0
    inlier_scale: float = 30.0  # unrelated Lund pairs over 50 m apart almost never reach 30
    min_inliers: int = 12  # fewer and an image is no result at all
    unknown_below: float = 0.5


@dataclass
class Ranked:
    image_id: int
    inliers: int
    votes: int
    cells: list[int]
    place: Place
    match: ImageMatch


@dataclass
class Estimate:
    lat: float | None
    lon: float | None
    confidence: float
    known: bool
    supporting: list[int] = field(default_factory=list)  # image ids averaged
    margin: float = 0.0
    strength: float = 0.0
    # With a calibrated collection (geolocate.query.calibrated): confidence is the model's
    # probability and ``curve`` today's curve beside it.
    calibrated: bool = False
    curve: float | None = None


def pool(
    per_cell: dict[int, list[ImageMatch]], params: PoolParams
) -> dict[int, tuple[ImageMatch, list[int]]]:
    """image id -> (its best match over all cells, the cells it was found in)."""
    best: dict[int, tuple[ImageMatch, list[int]]] = {}
    for cell_id in sorted(per_cell):
        for m in per_cell[cell_id]:
            if m.inliers < params.min_inliers:
                continue
            if m.image_id not in best:
                best[m.image_id] = (m, [cell_id])
                continue
            kept, cells = best[m.image_id]
            cells.append(cell_id)
            if (m.inliers, m.votes) > (kept.inliers, kept.votes):
                best[m.image_id] = (m, cells)
    return best


def rank(pooled: dict[int, tuple[ImageMatch, list[int]]], places: dict[int, Place]) -> list[Ranked]:
    """Results inside the prior, best first (inliers, then votes, then id)."""
    out = [
        Ranked(image_id, m.inliers, m.votes, cells, places[image_id], m)
        for image_id, (m, cells) in pooled.items()
        if image_id in places and places[image_id].in_prior
    ]
    out.sort(key=lambda r: (-r.inliers, -r.votes, r.image_id))
    return out


def estimate(ranked: list[Ranked], params: PoolParams) -> Estimate:
    if not ranked:
        return Estimate(None, None, 0.0, False)
    top = ranked[0]

    def metres(r: Ranked) -> float:
        return math.hypot(r.place.x - top.place.x, r.place.y - top.place.y)

    agree = [r for r in ranked if metres(r) <= params.consistent_m]
    rival = max((r.inliers for r in ranked if metres(r) > params.consistent_m), default=0)
    strength = 1.0 - math.exp(-top.inliers / params.inlier_scale)
    margin = (top.inliers - rival) / top.inliers
    confidence = round(1.0 - math.exp(-(top.inliers - rival) / params.inlier_scale), 4)
    weights = np.array([r.inliers for r in agree], dtype=float)
    lat = float(np.average([r.place.lat for r in agree], weights=weights))
    lon = float(np.average([r.place.lon for r in agree], weights=weights))
    return Estimate(
        lat=lat,
        lon=lon,
        confidence=confidence,
        known=confidence >= params.unknown_below,
        supporting=[r.image_id for r in agree],
        margin=round(margin, 4),
        strength=round(strength, 4),
    )
