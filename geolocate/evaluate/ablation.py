"""The query's stages switched on one at a time, re-ranked from one matching per query.

1. ``single cell``: only the cell whose best image has the most votes, ranked by votes;
2. ``pooled cells``: every intersecting cell, an image keeping its most votes;
3. ``+ verification``: ranked by fundamental-matrix inliers instead of votes;
4. ``+ prior filter``: results outside the prior dropped (the full query; equal to 3
   without a prior).

Stages 1 and 2 see only the images each cell offers for verification (its ``verify_top``
best-voted), so a single cell offers at most that many results; stage 3 sees every such
image verified (an ablation run verifies exhaustively: no early stop, no prior pruning).
"""

from dataclasses import replace

import numpy as np

from geolocate.catalogue.images import Place
from geolocate.evaluate.metrics import Hit, metres
from geolocate.evaluate.truth import QueryCase
from geolocate.query.match import ImageMatch
from geolocate.query.pipeline import QueryResult
from geolocate.query.pool import rank

STAGES = ("single cell", "pooled cells", "+ verification", "+ prior filter")
_NONE = np.zeros(0)


def stage_hits(
    result: QueryResult,
    case: QueryCase,
    match_ids: set[int] | None,
    top: int,
) -> dict[str, list[Hit]]:
    """The top results of each stage for one query."""
    per_cell, places = result.per_cell, result.places

    def hits(ranked: list[ImageMatch]) -> list[Hit]:
        found = [m for m in ranked if m.image_id in places]
        return [
            to_hit(i, m, places[m.image_id], case, match_ids) for i, m in enumerate(found[:top], 1)
        ]

    def by_votes(offered: list[tuple[int, int]]) -> list[ImageMatch]:
        ranked = sorted(offered, key=lambda iv: (-iv[1], iv[0]))
        return [ImageMatch(i, v, 0, _NONE, _NONE) for i, v in ranked]

    best_cell = min(
        (c for c in per_cell if per_cell[c]),
        key=lambda c: (-max(v for _, v in per_cell[c]), c),
        default=None,
    )
    most_votes: dict[int, int] = {}
    for offered in per_cell.values():
        for image_id, votes in offered:
            most_votes[image_id] = max(votes, most_votes.get(image_id, 0))
    # Verification and pooling as the query does them, with the post-filter switched off.
    unfiltered = {i: replace(p, in_prior=True) for i, p in places.items()}
    verified = rank(result.verified, unfiltered)
    return {
        STAGES[0]: hits(by_votes(per_cell[best_cell]) if best_cell is not None else []),
        STAGES[1]: hits(by_votes(list(most_votes.items()))),
        STAGES[2]: hits([r.match for r in verified]),
        STAGES[3]: hits([r.match for r in result.ranked]),  # the full query
    }


def to_hit(
    rank: int, m: ImageMatch, place: Place, case: QueryCase, match_ids: set[int] | None
) -> Hit:
    """A ranked result as an evaluation records it: with its distance to the truth."""
    return Hit(
        rank=rank,
        image_id=m.image_id,
        path=place.path,
        lat=place.lat,
        lon=place.lon,
        score=m.inliers,
        votes=m.votes,
        distance_m=round(metres(place.lat, place.lon, case.lat, case.lon), 2),
        is_match=None if match_ids is None else m.image_id in match_ids,
    )
