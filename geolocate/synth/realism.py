"""The realism statistic: SIFT + ratio test + fundamental-matrix RANSAC inliers of a pair.

The same measure the shared data README reports for real photos (Lund: pairs 0-10 m
apart, median ~220 inliers), and the pairs of synthetic views it is computed on: views of
one facade from points a few metres apart, and database views more than 500 m apart that
share no facade design.
"""

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from geolocate.synth.city import db_camera
from geolocate.synth.render import Camera, render
from geolocate.synth.textures import TextureCache
from geolocate.synth.world import FRONT, World

RATIO = 0.8
RANSAC_PX = 1.5
N_FEATURES = 4000


def sift(
    gray: NDArray[np.uint8], long_side: int | None = None
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Keypoint positions (in the input's pixels) and descriptors."""
    scale = 1.0
    if long_side is not None and max(gray.shape) != long_side:
        scale = long_side / max(gray.shape)
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        gray = np.asarray(small, dtype=np.uint8)
    detector = cv2.SIFT_create(nfeatures=N_FEATURES)  # type: ignore[attr-defined]
    kps, desc = detector.detectAndCompute(gray, None)
    pts = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2) / scale
    return pts, (desc if desc is not None else np.zeros((0, 128), np.float32))


def inliers(
    a: tuple[NDArray[np.float32], NDArray[np.float32]],
    b: tuple[NDArray[np.float32], NDArray[np.float32]],
) -> int:
    """F-matrix inliers (USAC_MAGSAC, 1.5 px) among ratio-test (0.8) matches."""
    (pa, da), (pb, db) = a, b
    if len(da) < 2 or len(db) < 2:
        return 0
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    if len(good) < 8:
        return 0
    p1 = pa[[m.queryIdx for m in good]]
    p2 = pb[[m.trainIdx for m in good]]
    _, mask = cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, RANSAC_PX, 0.999, 10000)
    return 0 if mask is None else int(mask.sum())


def near_pairs(
    world: World, n: int, offset_m: float = 4.0, distance_m: float = 10.0
) -> list[tuple[Camera, Camera]]:
    """Two database-style views of one street facade from points `offset_m` apart."""
    rng = np.random.default_rng([world.seed, 0x9EA2])
    fronts = np.flatnonzero((world.kind == FRONT) & world.urban & (world.width >= 12.0))
    pairs = []
    for i in rng.choice(fronts, size=min(n, len(fronts)), replace=False):
        normal = world.normal[i]
        mid = world.p0[i] + world.u[i] * world.width[i] / 2
        cams = []
        for shift in (-offset_m / 2, offset_m / 2):
            pos = mid + normal * distance_m + world.u[i] * shift
            look = mid - pos
            heading = math.degrees(math.atan2(look[0], look[1]))
            cams.append(db_camera(float(pos[0]), float(pos[1]), heading))
        pairs.append((cams[0], cams[1]))
    return pairs


def far_pairs(world: World, n: int, min_m: float = 500.0) -> list[tuple[Camera, Camera]]:
    """Database views (facing the street side) of sample points more than `min_m` apart."""
    rng = np.random.default_rng([world.seed, 0xFA2])
    lay = world.layout
    pairs: list[tuple[Camera, Camera]] = []
    for _ in range(100 * n):
        if len(pairs) == n:
            break
        i, j = rng.integers(lay.n_points, size=2)
        if math.hypot(lay.x[i] - lay.x[j], lay.y[i] - lay.y[j]) < min_m:
            continue
        side = 90.0 * (1 if rng.random() < 0.5 else -1)
        a, b = (
            db_camera(float(lay.x[k]), float(lay.y[k]), float(lay.bearing[k] + side))
            for k in (i, j)
        )
        pairs.append((a, b))
    return pairs


def pair_inliers(
    world: World, pairs: list[tuple[Camera, Camera]], distinct: bool = False
) -> list[int]:
    """Inliers per pair; with `distinct`, pairs that share a facade or design are skipped."""
    cache = TextureCache()
    out = []
    for ca, cb in pairs:
        (ia, ida), (ib, idb) = render(world, ca, cache), render(world, cb, cache)
        if distinct:
            fa, fb = set(np.unique(ida[ida >= 0])), set(np.unique(idb[idb >= 0]))
            ta = {int(world.template[f]) for f in fa} - {-1}
            tb = {int(world.template[f]) for f in fb} - {-1}
            if fa & fb or ta & tb:
                continue
        ga, gb = (np.asarray(cv2.cvtColor(x, cv2.COLOR_RGB2GRAY), dtype=np.uint8) for x in (ia, ib))
        out.append(inliers(sift(ga), sift(gb)))
    return out
