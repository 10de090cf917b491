"""Which cells a query searches after the coarse index (geolocate.query.preselect)."""

import numpy as np

from geolocate.features.sift import FEATURE_DTYPE
from geolocate.query.match import CellStats, CellVotes, Correspondences
from geolocate.query.preselect import MIN_VOTES, coarse_features, image_cells, preselect


def test_preselect_takes_the_cells_of_the_best_coarse_candidates_inside_the_prior() -> None:
    holding = image_cells({1: [10, 11], 2: [11, 12], 3: [13], 4: [14, 10], 5: [15]})
    assert holding == {10: [1, 4], 11: [1, 2], 12: [2], 13: [3], 14: [4], 15: [5]}

    def coarse(votes: dict[int, int]) -> CellVotes:
        image_ids = [i for i, n in votes.items() for _ in range(n)]
        db = np.zeros(len(image_ids), dtype=[("image_id", "i8")])
        db["image_id"] = image_ids
        keys = np.arange(len(image_ids))
        corr = Correspondences(keys, keys, np.zeros(len(keys), np.float32), db)
        return CellVotes(corr, [], CellStats(0, 0, 0, 0))

    found = coarse({13: 40, 11: 30, 15: 20, 10: MIN_VOTES, 14: MIN_VOTES - 1})
    assert preselect(found, [1, 2, 3, 4, 5], holding, 2) == [1, 2, 3]
    # an image outside the prior's cells takes no place among the best
    assert preselect(found, [1, 2, 4, 5], holding, 2) == [1, 2, 5]
    # image 14 has too few votes: cell 4 is searched for image 10 only
    assert preselect(found, [1, 2, 3, 4, 5], holding, 10) == [1, 2, 3, 4, 5]
    assert preselect(found, [2, 3, 4, 5], holding, 10) == [2, 3, 4, 5]
    assert preselect(coarse({14: MIN_VOTES - 1}), [1, 4], holding, 10) == []
    assert preselect(coarse({}), [1, 2, 3], holding, 10) == []


def test_coarse_search_takes_the_strongest_half_of_the_features_at_least_200() -> None:
    query = np.zeros(1000, dtype=FEATURE_DTYPE)
    query["x"] = np.arange(1000)  # SIFT's order: strongest first
    assert list(coarse_features(query)["x"]) == list(range(500))
    assert list(coarse_features(query[:301])["x"]) == list(range(200))  # half is under 200
    assert list(coarse_features(query[:150])["x"]) == list(range(150))  # a small query: all
