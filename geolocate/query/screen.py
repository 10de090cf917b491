"""The feature screen: search a cover of the cells with every query feature, the rest of
the cells only with the features that found a near neighbour in the cover.

Overlapping cells hold the same images many times over (a no-prior query meets every image
in several cells), and most features of a query match nothing anywhere: their nearest database
feature lies beyond the distance threshold. A feature can find a correspondence in a cell
only through a database feature under the threshold, and every database image of the cells
lies in some cell of a *cover* (cells that together hold every image). So, with exact
search, a feature with no neighbour under the threshold in the cover has none in any other
cell either, and leaving it out of the other cells changes no vote. FLANN's search is
approximate, so the screen can lose a correspondence the cover's search missed; the change
is measured (``bench/latency.py``), and ``MatchParams.screen = False`` searches every cell
with every feature, as the paper does.

The cover is greedy (most images not yet covered first, ties by cell id) over the
catalogue's cell members, so it is the same whichever engine searches the cells.
"""

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from geolocate.query.match import CellVotes, Correspondences, MatchParams

# Search these cells with these query features (None: all of them); votes by cell, in
# terms of the whole query's features.
Search = Callable[[list[int], np.ndarray | None], dict[int, CellVotes]]

MIN_CELLS = 3  # with fewer, the cover is (nearly) all of them: nothing to save


def cover(members: Mapping[int, Sequence[int]]) -> list[int]:
    """Cells (ids) that together hold every image of ``members`` (cell -> image ids): the
    greedy cover, most new images first, ties by the lower cell id."""
    left = {c: set(ids) for c, ids in members.items() if ids}
    chosen: list[int] = []
    while left:
        best = min(left, key=lambda c: (-len(left[c]), c))
        taken = left.pop(best)
        chosen.append(best)
        for c in list(left):
            left[c] -= taken
            if not left[c]:
                del left[c]
    return sorted(chosen)


def near_features(found: Sequence[CellVotes], n_query: int) -> np.ndarray:
    """Indices (ascending) of the query features with a neighbour under the distance
    threshold in any of ``found``."""
    near = np.zeros(n_query, dtype=bool)
    for votes in found:
        near[votes.near] = True
    return np.flatnonzero(near)


def widen(votes: CellVotes, kept: np.ndarray) -> CellVotes:
    """Votes of a search of ``query[kept]`` in terms of the whole query's features."""
    c = votes.corr
    corr = Correspondences(kept[c.q_idx], c.db_key, c.dist, c.db)
    return CellVotes(corr, votes.candidates, votes.stats, kept[votes.near])


def search_screened(
    cells: list[int],
    n_query: int,
    params: MatchParams,
    members: Callable[[list[int]], Mapping[int, Sequence[int]]],
    search: Search,
) -> tuple[dict[int, CellVotes], int]:
    """Votes of every cell in ``cells``, and how many query features were searched in all
    (a feature searched in L cells counts L times): the cover with every feature, the rest
    with the near ones (everything with every feature when ``params.screen`` is off)."""
    if not params.screen or len(cells) < MIN_CELLS:
        return search(cells, None), n_query * len(cells)
    first = cover(members(cells))
    found = search(first, None)
    kept = near_features(list(found.values()), n_query)
    rest = [c for c in cells if c not in found]
    if rest:
        found |= search(rest, kept)
    return found, n_query * len(first) + len(kept) * len(rest)
