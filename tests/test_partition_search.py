"""DKdt top tree, IKdt/DKdt visits and budgets, per-partition search and merging, rendezvous
placement: the pure parts of the distributed search, on real Lund SIFT features."""

import csv
import pickle

import cloudpickle
import numpy as np
import pytest
from photos import shared_data

from geolocate.distributed import toptree
from geolocate.distributed.placement import owner, owners, ranked
from geolocate.distributed.search import (
    dkdt_visits,
    ikdt_visits,
    merge,
    search_all,
    search_partition,
    split_budget,
)
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.flann import ROW_DTYPE, IndexNotPortable, IndexParams, LoadedIndex, build


@pytest.fixture(scope="module")
def lund_features():  # type: ignore[no-untyped-def]
    """Database descriptors and rows of Lund (image id = position), and one query's features."""
    root = shared_data() / "lund"
    with open(root / "manifest.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    db = [r for r in rows if r["role"] == "db"][:8]
    feats = [extract(load_gray(root / r["path"]).gray, 600) for r in db]
    table = np.zeros(sum(map(len, feats)), ROW_DTYPE)
    table["image_id"] = np.concatenate([np.full(len(f), i) for i, f in enumerate(feats)])
    for name in ("x", "y", "angle"):
        table[name] = np.concatenate([f[name] for f in feats])
    desc = np.concatenate([f["desc"] for f in feats])
    first_query = next(r for r in rows if r["role"] == "query")
    query = extract(load_gray(root / first_query["path"]).gray, 400)
    return desc, table, query


def reference_route(tree: toptree.TopTree, x: np.ndarray, st: float, node: int = 0) -> list[int]:
    """The routing rule written as plain recursion, one feature at a time."""
    if len(tree.nodes) == 0:
        return [0]
    dim, val, left, right = tree.nodes[node]
    out: list[int] = []
    for child, take in ((left, x[dim] <= val or abs(x[dim] - val) <= st),
                        (right, x[dim] > val or abs(x[dim] - val) <= st)):  # fmt: skip
        if take:
            out += [-(int(child) + 1)] if child < 0 else reference_route(tree, x, st, int(child))
    return out


@pytest.mark.parametrize("m", [1, 2, 3, 4, 8])
@pytest.mark.parametrize("split", ["median", "mean"])
def test_routing_equals_the_recursive_reference(lund_features, m: int, split: str) -> None:  # type: ignore[no-untyped-def]
    desc, _rows, query = lund_features
    tree = toptree.build_top_tree(desc[::10], m, split, seed=3)
    assert tree.n_leaves == m and tree.depth == toptree.levels_for(m)
    for st in (-1.0, 0.0, 6.0, 25.0):
        q_idx, leaves = toptree.route(tree, query["desc"], st)
        got = [sorted(leaves[q_idx == i].tolist()) for i in range(len(query))]
        want = [sorted(reference_route(tree, x.astype(np.float32), st)) for x in query["desc"]]
        assert got == want


def test_st_zero_gives_one_leaf_and_a_huge_st_gives_all(lund_features) -> None:  # type: ignore[no-untyped-def]
    desc, _rows, query = lund_features
    tree = toptree.build_top_tree(desc[::10], 8, "median", seed=1)
    one = dkdt_visits(tree, query["desc"], 0.0, 1000)
    assert (one.leaves_per_feature() == 1).all()
    # ... the very leaf a database feature descends to
    assert (one.partition == toptree.leaf_of(tree, query["desc"])).all()
    every = dkdt_visits(tree, query["desc"], 256.0, 1000)
    assert (every.leaves_per_feature() == 8).all()
    some = dkdt_visits(tree, query["desc"], 12.8, 1000)
    assert 1 < some.leaves_per_feature().mean() < 8


def test_median_split_balances_the_leaves(lund_features) -> None:  # type: ignore[no-untyped-def]
    desc, _rows, _q = lund_features
    tree = toptree.build_top_tree(desc[::5], 8, "median", seed=1)
    counts = np.bincount(toptree.leaf_of(tree, desc), minlength=8)
    assert counts.sum() == len(desc) and counts.min() > 0.6 * len(desc) / 8


def test_top_tree_file_is_deterministic_and_checked(lund_features, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from geolocate.index.flann import CorruptIndex

    desc, _rows, _q = lund_features
    a, sha_a = toptree.save(toptree.build_top_tree(desc[::7], 4, "mean", 5), tmp_path / "a")
    b, sha_b = toptree.save(toptree.build_top_tree(desc[::7], 4, "mean", 5), tmp_path / "b")
    assert sha_a == sha_b and a.read_bytes() == b.read_bytes()
    again = toptree.build_top_tree(desc[::7], 4, "mean", 5)
    assert (toptree.load(a, sha_a).nodes == again.nodes).all()
    data = bytearray(a.read_bytes())
    data[-3] ^= 1
    a.write_bytes(bytes(data))
    with pytest.raises(CorruptIndex, match="does not match its checksum"):
        toptree.load(a, sha_a)


@pytest.mark.parametrize(("budget", "leaves"), [(1000, 1), (1000, 3), (7, 3), (128, 8), (2, 5)])
def test_budgets_sum_to_b(budget: int, leaves: int) -> None:
    q_idx = np.repeat(np.arange(4), leaves)
    checks = split_budget(budget, q_idx)
    assert (np.bincount(q_idx, weights=checks) == budget).all()
    assert checks.max() - checks.min() <= 1  # shared evenly: B/L each
    ik = ikdt_visits(4, leaves, budget)
    assert (np.bincount(ik.q_idx, weights=ik.checks, minlength=4) == budget).all()
    assert (ik.checks >= 1).all()  # a zero share is no visit (B < M)
    assert (ik.leaves_per_feature() == min(leaves, budget)).all()


def test_dkdt_budgets_follow_the_leaf_count(lund_features) -> None:  # type: ignore[no-untyped-def]
    desc, _rows, query = lund_features
    tree = toptree.build_top_tree(desc[::10], 8, "median", seed=1)
    visits = dkdt_visits(tree, query["desc"], 12.8, 1000)
    per_feature = np.bincount(visits.q_idx, weights=visits.checks, minlength=len(query))
    assert (per_feature == 1000).all()
    n_leaves = visits.leaves_per_feature()[visits.q_idx]
    assert (visits.checks == 1000 // n_leaves + (visits.checks > 1000 // n_leaves)).all()


def test_merge_keeps_the_nearest_k_over_partitions() -> None:
    from geolocate.distributed.search import PartitionHits, db_key

    rng = np.random.default_rng(0)
    hits = []
    for p in range(3):
        q_idx = np.sort(rng.choice(10, size=6, replace=False))
        rows_idx = rng.integers(0, 50, size=(6, 4))
        rows_idx[0, 3] = -1  # a partition with fewer rows than k
        dist = np.sort(rng.random((6, 4)).astype(np.float32), axis=1)
        dist[rows_idx < 0] = np.inf
        rows = np.zeros((6, 4), ROW_DTYPE)
        rows["image_id"] = p * 100 + rows_idx
        hits.append(PartitionHits(p, q_idx, rows_idx, dist, rows))
    merged = merge(10, 4, reversed(hits))
    for q in range(10):
        pool = sorted(
            (float(h.dist[i, j]), int(db_key(h.partition, h.row_idx[i, j])))
            for h in hits for i in np.flatnonzero(h.q_idx == q)
            for j in range(4) if h.row_idx[i, j] >= 0
        )[:4]  # fmt: skip
        pairs = zip(merged.dist[q], merged.db_key[q], strict=True)
        got = [(float(d), int(k)) for d, k in pairs if k >= 0]
        assert got == pool
        assert (merged.db_key[q][len(pool) :] == -1).all()


def test_dkdt_with_one_leaf_is_the_single_index(lund_features, tmp_path) -> None:  # type: ignore[no-untyped-def]
    desc, rows, query = lund_features
    tree = toptree.build_top_tree(desc[::10], 1)
    leaf = toptree.leaf_of(tree, desc)
    assert (leaf == 0).all()  # M = 1: every feature in the one leaf, in the same order
    folder, manifest = build(tmp_path, "single", desc[leaf == 0], rows[leaf == 0], IndexParams())
    index = LoadedIndex(folder, manifest)
    visits = dkdt_visits(tree, query["desc"], 12.8, 200)
    assert (visits.checks == 200).all()
    merged = search_all({0: index}, query["desc"], visits, 4)
    nn, dist = index.search(query["desc"], 4, 200)
    assert (merged.db_key == nn).all() and np.allclose(merged.dist, dist)
    assert (merged.rows == index.rows[nn]).all()  # the index keeps keypoints in fixed point


def test_search_partition_groups_features_by_budget(lund_features, tmp_path) -> None:  # type: ignore[no-untyped-def]
    desc, rows, query = lund_features
    folder, manifest = build(tmp_path, "p", desc, rows, IndexParams())
    index = LoadedIndex(folder, manifest)
    q_idx = np.arange(len(query))
    checks = np.where(q_idx % 2 == 0, 16, 400).astype(np.int32)
    hits = search_partition(index, 0, query["desc"], q_idx, checks, 4)
    for c in (16, 400):
        nn, _d = index.search(query["desc"][checks == c], 4, c)
        assert (hits.row_idx[checks == c] == nn).all()


def test_a_loaded_index_refuses_to_be_pickled(lund_features, tmp_path) -> None:  # type: ignore[no-untyped-def]
    desc, rows, _q = lund_features
    folder, manifest = build(tmp_path, "p", desc[:500], rows[:500], IndexParams())
    index = LoadedIndex(folder, manifest)
    for dumps in (pickle.dumps, cloudpickle.dumps):
        with pytest.raises(IndexNotPortable, match="cannot leave the process that loaded it"):
            dumps(index)
        with pytest.raises(IndexNotPortable):
            dumps(index._searcher._flann)  # type: ignore[attr-defined]
        with pytest.raises(IndexNotPortable):
            dumps({"inside": [index]})


def test_rendezvous_moves_only_the_cells_of_the_worker_that_changed() -> None:
    cells = list(range(2000))
    three = ["tcp://10.0.0.1:1", "tcp://10.0.0.2:1", "tcp://10.0.0.3:1"]
    before = owners(cells, three)
    assert owners(cells, list(reversed(three))) == before  # order of the list is irrelevant
    shares = np.bincount([three.index(w) for w in before.values()])
    assert shares.min() > 0.25 * len(cells)  # spread about evenly
    four = [*three, "tcp://10.0.0.4:1"]
    after = owners(cells, four)
    moved = [c for c in cells if after[c] != before[c]]
    assert all(after[c] == four[3] for c in moved)  # only to the newcomer
    assert 0.15 * len(cells) < len(moved) < 0.35 * len(cells)
    two = [three[0], three[2]]
    gone = owners(cells, two)
    for c in cells:  # a leaving worker's cells go to their runner-up; others stay
        if before[c] == three[1]:
            assert gone[c] == next(w for w in ranked(c, three) if w != three[1])
        else:
            assert gone[c] == before[c]
    assert owner(7, ["a"]) == "a"
    with pytest.raises(ValueError):
        owner(7, [])
