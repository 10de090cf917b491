"""A query photo's SIFT features, possibly more of them from a larger image than the
database stores (asymmetric extraction).

A query extracted at a larger ``max_side`` finds its features at a finer scale; its
keypoints are then expressed in the frame the database's extraction would have used for
the same photo (the database's ``max_side``), so that RANSAC's pixel threshold, the
drawings and the calibrated spread read one scale whatever the query took. Descriptors
and orientations do not depend on the frame.
"""

from pathlib import Path

import numpy as np

from geolocate.errors import InvalidOption
from geolocate.features.image import load_gray
from geolocate.features.sift import extract

MIN_SIDE = 64  # SIFT needs a few octaves


def check(max_features: int | None, max_side: int | None) -> None:
    """InvalidOption for a query setting no extraction could use."""
    if max_features is not None and max_features < 1:
        raise InvalidOption("max_features", max_features, "must be at least 1")
    if max_side is not None and max_side < MIN_SIDE:
        raise InvalidOption("max_side", max_side, f"must be at least {MIN_SIDE} pixels")


def query_features(photo: Path, max_side: int, max_features: int, db_side: int) -> np.ndarray:
    """``photo``'s features (FEATURE_DTYPE) at ``max_side``/``max_features``, keypoints in
    the frame of a database extraction at ``db_side``."""
    loaded = load_gray(photo, max_side)
    found = extract(loaded.gray, max_features)
    long_side = max(loaded.width, loaded.height)
    taken = max(loaded.gray.shape)
    frame = min(long_side, db_side) if long_side else taken
    if taken != frame and len(found):
        f = np.float32(frame / taken)
        found["x"] *= f
        found["y"] *= f
        found["size"] *= f
    return found
