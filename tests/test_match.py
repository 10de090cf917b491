"""FLANN indexes and per-cell matching on real photos (../shared/data/lund)."""

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from photos import shared_data

from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.flann import ROW_DTYPE, CorruptIndex, IndexParams, LoadedIndex, build
from geolocate.query.match import MatchParams, match_cell
from geolocate.query.pool import Estimate, Place, PoolParams, estimate, pool, rank


def metres(a: dict[str, str], b: dict[str, str]) -> float:
    la, lb = float(a["lat"]), float(b["lat"])
    dx = (float(a["lon"]) - float(b["lon"])) * 111_320 * math.cos(math.radians(la))
    return math.hypot((la - lb) * 111_320, dx)


@pytest.fixture(scope="module")
def lund(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """One index over Lund's database photos (image id = position in ``db``)."""
    root = shared_data() / "lund"
    with open(root / "manifest.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    db = [r for r in rows if r["role"] == "db"]
    queries = [r for r in rows if r["role"] == "query"]
    feats = [extract(load_gray(root / r["path"]).gray) for r in db]
    table = np.zeros(sum(map(len, feats)), ROW_DTYPE)
    table["image_id"] = np.concatenate([np.full(len(f), i) for i, f in enumerate(feats)])
    for name in ("x", "y", "angle"):
        table[name] = np.concatenate([f[name] for f in feats])
    desc = np.concatenate([f["desc"] for f in feats])
    folder, manifest = build(tmp_path_factory.mktemp("idx"), "lund", desc, table, IndexParams())
    return root, db, queries, folder, manifest


@pytest.mark.slow
def test_every_lund_query_is_matched_within_30_m(lund) -> None:  # type: ignore[no-untyped-def]
    root, db, queries, folder, manifest = lund
    index = LoadedIndex(folder, manifest)
    for q in queries:
        results, stats = match_cell(index, extract(load_gray(root / q["path"]).gray), MatchParams())
        assert stats.correspondences == 4 * 1000
        assert stats.after_rotation <= stats.after_distance <= stats.correspondences
        assert results, q["path"]
        best = results[0]
        assert metres(q, db[best.image_id]) <= 30, (q["path"], db[best.image_id]["path"])
        assert best.inliers >= 30 and len(best.query_idx) == best.inliers


def test_rotation_filter_drops_matches_of_a_rotated_photo(lund) -> None:  # type: ignore[no-untyped-def]
    root, _db, queries, folder, manifest = lund
    index = LoadedIndex(folder, manifest)
    gray = load_gray(root / queries[0]["path"]).gray
    upright = match_cell(index, extract(gray), MatchParams())[1]
    turned = match_cell(index, extract(cv2.rotate(gray, cv2.ROTATE_90_CLOCKWISE)), MatchParams())[1]
    # SIFT is rotation invariant, so descriptors still match; the keypoint angles do not.
    assert turned.after_distance > 0.5 * upright.after_distance
    assert turned.after_rotation < 0.1 * upright.after_rotation
    loose = match_cell(
        index, extract(cv2.rotate(gray, cv2.ROTATE_90_CLOCKWISE)), MatchParams(max_rotation=np.pi)
    )[1]
    assert loose.after_rotation == loose.after_distance


def test_damaged_index_files_are_refused(lund, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import shutil

    _root, _db, _q, folder, manifest = lund
    for name, damage in [
        ("flann.idx", lambda b: b[: len(b) // 2]),  # truncated
        ("desc.npy", lambda b: b[:-1] + bytes([b[-1] ^ 1])),  # one bit
        ("rows.npy", lambda b: b""),
    ]:
        copy = tmp_path / f"copy-{name}"
        shutil.copytree(folder, copy)
        target = copy / name
        target.write_bytes(damage(target.read_bytes()))
        with pytest.raises(CorruptIndex, match=name.replace(".", r"\.")):
            LoadedIndex(copy, manifest)


def test_pooling_keeps_the_best_score_and_confidence_needs_a_margin(lund) -> None:  # type: ignore[no-untyped-def]
    root, db, queries, folder, manifest = lund
    index = LoadedIndex(folder, manifest)
    q = queries[4]
    results, _ = match_cell(index, extract(load_gray(root / q["path"]).gray), MatchParams())
    weaker = [type(m)(m.image_id, m.votes, m.inliers // 2, m.query_idx, m.db_xy) for m in results]
    pooled = pool({1: results, 2: weaker}, PoolParams())
    for m in results:
        if m.inliers >= PoolParams().min_inliers:
            kept, cells = pooled[m.image_id]
            assert kept.inliers == m.inliers and cells[0] == 1

    def place(i: int, shift_m: float = 0.0) -> Place:
        lat, lon = float(db[i]["lat"]), float(db[i]["lon"])
        return Place(lat, lon, x=i * 6.0 + shift_m, y=0.0, path=db[i]["path"])

    near = estimate(rank(pooled, {i: place(i) for i in range(len(db))}), PoolParams())
    assert near.known and near.confidence > 0.5
    assert metres(q, {"lat": str(near.lat), "lon": str(near.lon)}) <= 30
    # The same scores, but the runner-up placed 5 km away: the photo no longer tells.
    ranked = rank(pooled, {i: place(i) for i in range(len(db))})
    far = {r.image_id: place(r.image_id, 5000.0 if k == 1 else 0.0) for k, r in enumerate(ranked)}
    split = estimate(rank(pooled, far), PoolParams())
    assert split.confidence < near.confidence
    assert isinstance(split, Estimate) and split.margin < near.margin


def test_one_index_searched_in_parts_on_threads_finds_the_same_neighbours(lund) -> None:  # type: ignore[no-untyped-def]
    from concurrent.futures import ThreadPoolExecutor

    from geolocate.query.searchers import SPLIT, split_knn

    root, _db, queries, folder, manifest = lund
    index = LoadedIndex(folder, manifest)
    desc = extract(load_gray(root / queries[0]["path"]).gray)["desc"]
    assert len(desc) > 3 * SPLIT  # several parts, the last one short
    with ThreadPoolExecutor(2) as pool:
        nn, dist = split_knn(index, lambda fn, items: list(pool.map(fn, items)))(desc, 4, 192)
    whole = index.search(desc, 4, 192)
    assert nn.shape == (len(desc), 4)
    assert (nn == whole[0]).all() and (dist == whole[1]).all()
