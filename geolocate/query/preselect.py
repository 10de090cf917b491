"""Which cells a query searches after the coarse index (:mod:`geolocate.index.coarse`):
those holding the coarse search's best-voted images.

The coarse search's candidates are the images with at least :data:`MIN_VOTES` votes (its
filtered correspondences), most votes first. The cells searched are the cells (of those the
prior selected) that hold any of the ``top`` best of them; a query whose coarse search
offers no candidate searches no cell and is answered "unknown" at once, as an unrelated
photo is.

The floor is lower than verification's (8 matches) on purpose: in one index over
everything, look-alikes from elsewhere take some of the true image's neighbours, which its
own smaller cell gives back. On the demo city, the image a query's cells answered with had
under 8 coarse votes in 1 of 17 right answers (7), and at least 4 in all of them (measured
when the coarse search took every feature; the recall held with half, below).

The coarse search takes only the query's strongest features (:func:`coarse_features`): it
chooses cells, it does not answer, and SIFT's strongest responses are its most repeatable
features. The cells it chooses are then searched with every feature. On the demo city half
of them (at least 200) halved the coarse search and chose about half as many cells, at the
same recall within 80 m @1 and @5 with and without a prior (bench/latency.py).
"""

import math
from collections.abc import Mapping, Sequence

import numpy as np

from geolocate.query.match import CellVotes

MIN_VOTES = 4
SHARE = 0.5  # of the query's features the coarse search takes, strongest first ...
MIN_FEATURES = 200  # ... but at least this many (every feature of a smaller query)


def coarse_features(query: np.ndarray) -> np.ndarray:
    """The features the coarse search takes: the strongest :data:`SHARE` of ``query``, at
    least :data:`MIN_FEATURES`. ``query`` is in SIFT's order, strongest response first
    (:func:`geolocate.features.sift.extract`; the feature store keeps that order)."""
    n = max(math.ceil(len(query) * SHARE), min(len(query), MIN_FEATURES))
    return query[:n]


def image_cells(members: Mapping[int, Sequence[int]]) -> dict[int, list[int]]:
    """image id -> the cells (ascending) that hold it, from cell -> image ids."""
    found: dict[int, list[int]] = {}
    for cell_id in sorted(members):
        for image_id in members[cell_id]:
            found.setdefault(image_id, []).append(cell_id)
    return found


def preselect(
    coarse: CellVotes, cells: Sequence[int], holding: Mapping[int, Sequence[int]], top: int
) -> list[int]:
    """The cells of ``cells`` holding any of the ``top`` best-voted images of ``coarse``
    (with :data:`MIN_VOTES` or more) that lie in them (``holding``: image -> cells),
    ascending."""
    allowed = set(cells)
    chosen: set[int] = set()
    taken = 0
    ids, votes = np.unique(coarse.corr.db["image_id"], return_counts=True)
    for at in np.lexsort((ids, -votes)):  # most votes first, ties by id
        if votes[at] < MIN_VOTES:
            break
        image_id = int(ids[at])
        inside = [c for c in holding.get(image_id, ()) if c in allowed]
        if not inside:
            continue  # outside the prior's cells: the post-filter would drop it anyway
        chosen.update(inside)
        taken += 1
        if taken == top:
            break
    return sorted(chosen)
