"""The query's stages switched on one at a time, re-ranked from one matching per query.

1. ``single cell``: only the cell whose best image has the most votes, ranked by votes;
2. ``pooled cells``: every intersecting cell, an image keeping its most votes;
3. ``+ verification``: ranked by fundamental-matrix inliers instead of votes;
4. ``+ prior filter``: results outside the prior dropped (the full query; equal to 3
   without a prior).

Stages 1 and 2 see only the images that reached verification (the ``verify_top``
best-voted of each cell), so a single cell offers at most that many results.
"""

from dataclasses import replace

from geolocate.catalogue.images import Place
from geolocate.evaluate.metrics import Hit, metres
from geolocate.evaluate.truth import QueryCase
from geolocate.query.match import ImageMatch
from geolocate.query.pipeline import QueryResult
from geolocate.query.pool import PoolParams, pool, rank

STAGES = ("single cell", "pooled cells", "+ verification", "+ prior filter")


def stage_hits(
    result: QueryResult,
    case: QueryCase,
    match_ids: set[int] | None,
    top: int,
    pool_params: PoolParams,
) -> dict[str, list[Hit]]:
    """The top results of each stage for one query."""
    per_cell, places = result.per_cell, result.places

    def hits(ranked: list[ImageMatch]) -> list[Hit]:
        found = [m for m in ranked if m.image_id in places]
        return [
            to_hit(i, m, places[m.image_id], case, match_ids) for i, m in enumerate(found[:top], 1)
        ]

    def by_votes(matches: list[ImageMatch]) -> list[ImageMatch]:
        return sorted(matches, key=lambda m: (-m.votes, m.image_id))

    best_cell = min(
        (c for c in per_cell if per_cell[c]),
        key=lambda c: (-max(m.votes for m in per_cell[c]), c),
        default=None,
    )
    most_votes: dict[int, ImageMatch] = {}
    for matches in per_cell.values():
        for m in matches:
            if m.image_id not in most_votes or m.votes > most_votes[m.image_id].votes:
                most_votes[m.image_id] = m
    # Verification and pooling as the query does them, with the post-filter switched off.
    unfiltered = {i: replace(p, in_prior=True) for i, p in places.items()}
    verified = rank(pool(per_cell, pool_params), unfiltered)
    return {
        STAGES[0]: hits(by_votes(per_cell[best_cell]) if best_cell is not None else []),
        STAGES[1]: hits(by_votes(list(most_votes.values()))),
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
