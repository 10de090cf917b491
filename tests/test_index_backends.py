"""Index backends on real SIFT (../shared/data): compact rows, the faiss IVF-SQ8 backend
beside FLANN, the --backend option, and old-layout folders detected and rebuilt."""

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyflann
import pytest
from flow import cli, metres, prepared
from photos import manifest as set_manifest
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.catalogue import cellsets
from geolocate.evaluate import runs
from geolocate.evaluate.job import EvaluationJob, run_evaluation
from geolocate.evaluate.runner import EvalOptions
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index import build as index_build
from geolocate.index import rows as row_codec
from geolocate.index.flann import ROW_DTYPE, CorruptIndex, IndexParams, LoadedIndex, build
from geolocate.index.ivf import IvfParams
from geolocate.query.match import MatchParams, match_cell
from geolocate.workspace import Workspace


@pytest.fixture(scope="module")
def lund(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Lund's database features (rows: image id = position in ``db``) and query features."""
    root = shared_data() / "lund"
    with open(root / "manifest.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    db = [r for r in rows if r["role"] == "db"]
    feats = [extract(load_gray(root / r["path"]).gray) for r in db]
    queries = [(r, extract(load_gray(root / r["path"]).gray)) for r in rows if r["role"] == "query"]
    table = np.zeros(sum(map(len, feats)), ROW_DTYPE)
    table["image_id"] = np.concatenate([np.full(len(f), i) for i, f in enumerate(feats)])
    for name in ("x", "y", "angle"):
        table[name] = np.concatenate([f[name] for f in feats])
    desc = np.concatenate([f["desc"] for f in feats])
    return db, queries, desc, table, tmp_path_factory.mktemp("idx")


def exact_nn(desc: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Squared L2 distance of every query to its true nearest neighbour (brute force)."""
    d = desc.astype(np.float32)
    out = np.empty(len(queries), np.float32)
    norms = (d * d).sum(1)
    for start in range(0, len(queries), 512):
        q = queries[start : start + 512].astype(np.float32)
        dist = norms[None, :] - 2 * q @ d.T + (q * q).sum(1)[:, None]
        out[start : start + 512] = np.maximum(dist.min(1), 0)
    return out


@pytest.mark.slow
def test_rows_take_6_bytes_and_decode_within_their_steps(lund) -> None:  # type: ignore[no-untyped-def]
    _db, _q, _desc, table, _ = lund
    stored, runs, decoding = row_codec.encode(table)
    assert stored.dtype.itemsize == 6 and len(runs) == len(np.unique(table["image_id"]))
    back = row_codec.Rows(stored, runs, decoding["xy_step"])[np.arange(len(table))]
    assert np.array_equal(back["image_id"], table["image_id"])
    assert decoding["xy_step"] <= 1 / 64  # Lund photos are 1024 px wide
    assert np.abs(back["x"] - table["x"]).max() <= decoding["xy_step"] / 2
    assert np.abs(back["y"] - table["y"]).max() <= decoding["xy_step"] / 2
    turn = np.abs((back["angle"] - table["angle"] + np.pi) % (2 * np.pi) - np.pi)
    assert turn.max() <= row_codec.ANGLE_STEP
    # Rows in any order decode the same (they take more runs); -1 reads the last row.
    shuffled = table[np.random.default_rng(0).permutation(len(table))]
    s2, r2, d2 = row_codec.encode(shuffled)
    again = row_codec.Rows(s2, r2, d2["xy_step"])
    picks = np.array([[0, 5], [len(table) - 1, -1]])
    assert np.array_equal(again[picks]["image_id"], shuffled["image_id"][picks])
    assert np.array_equal(again["image_id"], shuffled["image_id"])


@pytest.mark.slow
def test_faiss_backend_finds_the_true_nearest_neighbour_and_localizes_lund(lund) -> None:  # type: ignore[no-untyped-def]
    db, queries, desc, table, tmp = lund
    folder, manifest = build(tmp, "ivf", desc, table, IvfParams())
    assert manifest.backend == "faiss-ivfsq8"
    assert set(manifest.files) == {"rows.npy", "runs.npy", "ivf.faiss"}
    index = LoadedIndex(folder, manifest)
    assert index.desc is None  # the codes are the descriptors
    q = np.concatenate([f["desc"] for _, f in queries])
    _nn, dist = index.search(q, 4, MatchParams.checks)
    truth = exact_nn(desc, q)
    # 8-bit direct codes are exact: the distance of a found true neighbour is the true one.
    assert np.mean(np.isclose(dist[:, 0], truth, rtol=1e-5, atol=0.5)) >= 0.95
    assert np.all(dist[:, 0] >= truth - 0.5)
    for row, feats in queries:
        results, _ = match_cell(index, feats, MatchParams())
        best = results[0]
        truth_row = db[best.image_id]
        lat, lon = float(row["lat"]), float(row["lon"])
        assert metres(lat, lon, float(truth_row["lat"]), float(truth_row["lon"])) <= 30
    # Fewer lists probed, fewer true neighbours: --checks still trades speed for accuracy.
    _nn, few = index.search(q, 1, 8)
    assert np.mean(np.isclose(few[:, 0], truth, atol=0.5)) < np.mean(
        np.isclose(dist[:, 0], truth, atol=0.5)
    )
    index.close()


def test_flann_index_reads_the_same_rows_through_compact_storage(lund) -> None:  # type: ignore[no-untyped-def]
    _db, queries, desc, table, tmp = lund
    folder, manifest = build(tmp, "flann", desc, table, IndexParams())
    assert manifest.files["rows.npy"]["bytes"] < 6 * len(table) + 200
    index = LoadedIndex(folder, manifest)
    nn, _ = index.search(queries[0][1]["desc"], 4, 128)
    got = index.rows[nn]
    assert got.dtype == ROW_DTYPE and got.shape == nn.shape
    assert np.array_equal(got["image_id"], table["image_id"][nn])
    assert np.allclose(got["x"], table["x"][nn], atol=1 / 64)
    index.close()


def test_flann_builds_with_one_seed_find_the_same_neighbours(lund) -> None:  # type: ignore[no-untyped-def]
    _db, queries, desc, table, tmp = lund
    q = np.concatenate([f["desc"] for _, f in queries])

    def neighbours(params: IndexParams) -> tuple[np.ndarray, bytes]:
        folder, manifest = build(tmp, "seeded", desc, table, params)
        index = LoadedIndex(folder, manifest)
        try:
            nn, dist = index.search(q, 2, 32)  # a bounded search: it depends on the trees
            return np.stack([nn, dist]), (folder / "flann.idx").read_bytes()
        finally:
            index.close()

    (first, first_file), (again, again_file) = neighbours(IndexParams()), neighbours(IndexParams())
    other, _ = neighbours(IndexParams(seed=2))
    assert np.array_equal(first, again)  # the seed reaches FLANN: the same trees
    assert not np.array_equal(first, other)  # and it matters
    # Not the same bytes: FLANN saves its nodes with their in-memory child pointers, so an
    # index is known by its data_sha256 (descriptors and rows), not flann.idx's.
    assert len(first_file) == len(again_file)


@pytest.mark.slow
def test_a_search_without_a_budget_gets_the_one_its_index_was_built_for(lund) -> None:  # type: ignore[no-untyped-def]
    """Fewer trees need more leaves for the same recall: a query that names no --checks
    searches each index at its own budget, so a collection on 4 trees keeps its answers."""
    _db, queries, desc, table, tmp = lund
    q = np.concatenate([f["desc"] for _, f in queries])
    expected = {IndexParams(trees=4): 128, IndexParams(trees=2): 192, IvfParams(): 128}
    for params, budget in expected.items():
        folder, manifest = build(tmp, f"budget-{params.as_dict()}", desc, table, params)
        index = LoadedIndex(folder, manifest)
        try:
            assert index.default_checks == budget, params
            assert np.array_equal(
                np.stack(index.search(q, 4)), np.stack(index.search(q, 4, budget))
            )
        finally:
            index.close()


def _old_layout_folder(folder: Path, desc: np.ndarray, table: np.ndarray) -> dict[str, object]:
    """An index folder exactly as the previous version wrote it (20-byte rows, layout 1)."""
    from geolocate.hashing import sha256_hex

    folder.mkdir(parents=True)
    old_rows = np.zeros(
        len(table), [("image_id", "<i8"), ("x", "<f4"), ("y", "<f4"), ("angle", "<f4")]
    )
    for name in ("image_id", "x", "y", "angle"):
        old_rows[name] = table[name]
    np.save(folder / "desc.npy", desc)
    np.save(folder / "rows.npy", old_rows)
    flann = pyflann.FLANN()
    flann.build_index(desc, algorithm="kdtree", trees=4, random_seed=1)
    flann.save_index(str(folder / "flann.idx").encode())
    flann.delete_index()
    files = {
        n: {"bytes": (folder / n).stat().st_size, "sha256": sha256_hex(folder / n)}
        for n in ("flann.idx", "desc.npy", "rows.npy")
    }
    return {
        "backend": "flann-kdtree",
        "params": {"algorithm": "kdtree", "trees": 4, "seed": 1},
        "n_features": len(desc),
        "files": files,
        "versions": {},
    }


@pytest.mark.slow
def test_an_old_layout_index_is_refused_and_rebuilt(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=100)  # one cell
    with engine.connect() as conn:
        cell_id, path = conn.execute(text("SELECT cell_id, path FROM cell_indexes")).one()
        image_ids = cellsets.members(conn, cell_id)
        from geolocate.index.gather import gather

        desc, table = gather(conn, tmp_path, image_ids)
    old = tmp_path / "indexes" / "old-layout"
    manifest = _old_layout_folder(old, desc, table)
    with engine.begin() as conn:
        conn.execute(
            text(
                "UPDATE cell_indexes SET path = :p, manifest = CAST(:m AS jsonb), "
                "params = CAST(:params AS jsonb) WHERE cell_id = :c"
            ),
            {
                "p": str(old.relative_to(tmp_path)),
                "m": json.dumps(manifest),
                "params": json.dumps(manifest["params"]),
                "c": cell_id,
            },
        )
    shutil.rmtree(tmp_path / path)
    with pytest.raises(CorruptIndex, match="built by an older version"):
        index_build.load(engine, tmp_path, cell_id)
    ws = Workspace(engine, tmp_path, "lund")
    todo = index_build.plan(ws, index_build.IndexOptions(params=IndexParams()))
    assert todo == [(cell_id, "built by an older version (index layout changed)")]
    # A query meeting it rebuilds it and says so; the rebuilt one is in the new layout.
    photo = shared_data() / "lund" / "images" / "02.jpg"
    answer = json.loads(cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json").stdout)
    assert any("older version" in n and "rebuilt" in n for n in answer["notes"])
    assert answer["results"]
    rebuilt = index_build.load(engine, tmp_path, cell_id)
    assert rebuilt.rows.stored.dtype == row_codec.STORED_ROW_DTYPE
    assert rebuilt.manifest.params["trees"] == 4  # the rebuild keeps what the index had
    assert index_build.plan(ws, index_build.IndexOptions()) == []


@pytest.mark.slow
def test_backend_option_switches_and_keeps_a_collections_backend(
    engine: Engine, db_url: URL, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Stored runs are reused only from clean code: as if this checkout had no edits.
    monkeypatch.setattr(runs, "code_version", lambda: "0.test")
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    bad = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--backend", "nosuch")
    assert bad.exit_code == 2
    assert "--backend nosuch: unknown index backend (choose flann or faiss-ivfsq8)" in bad.output
    mixed = cli(
        db_url,
        tmp_path,
        "index",
        "build",
        "-c",
        "lund",
        "--backend",
        "faiss-ivfsq8",
        "--trees",
        "3",
    )
    assert mixed.exit_code == 2 and "--trees is for --backend flann" in mixed.output

    two = tmp_path / "two-queries"  # a stored run is reused only on the indexes it was made on
    two.mkdir()
    for row in [r for r in set_manifest("lund").values() if r["role"] == "query"][:2]:
        shutil.copy(shared_data() / "lund" / row["path"], two)

    def evaluated() -> EvaluationJob:  # as the demo evaluates: a stored run may answer
        return run_evaluation(Workspace(engine, tmp_path, "lund"), two, EvalOptions())

    on_flann = evaluated()
    again = evaluated()
    assert again.reused and again.run_id == on_flann.run_id  # the same indexes

    switched = cli(
        db_url, tmp_path, "index", "build", "-c", "lund", "--backend", "faiss-ivfsq8", "--json"
    )
    assert switched.exit_code == 0, switched.output
    on_faiss = evaluated()
    assert not on_faiss.reused and on_faiss.run_id != on_flann.run_id  # other indexes
    results = json.loads(switched.stdout)
    assert results and all(r["reason"].startswith("backend changed") for r in results)
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT backend, path, manifest FROM cell_indexes")).all()
        shown = set(conn.execute(text("SELECT index_backend FROM cell_stats")).scalars())
    assert {r.backend for r in rows} == {"faiss-ivfsq8"} == shown
    for r in rows:
        assert (tmp_path / r.path / "ivf.faiss").stat().st_size == r.manifest["files"]["ivf.faiss"][
            "bytes"
        ]
        assert not (tmp_path / r.path / "flann.idx").exists()
    kept = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--json")
    assert json.loads(kept.stdout) == []  # no --backend: the collection stays on faiss

    for photo in sorted((shared_data() / "lund" / "images").glob("*.jpg"))[:3]:
        answer = json.loads(
            cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json").stdout
        )
        assert answer["results"] and answer["notes"] == []

    back = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--backend", "flann", "--json")
    assert {r["reason"] for r in json.loads(back.stdout)} == {
        "backend changed (faiss-ivfsq8 -> flann-kdtree)"
    }


@pytest.mark.slow
def test_damaged_faiss_index_is_detected_and_rebuilt(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=100)
    assert (
        cli(db_url, tmp_path, "index", "build", "-c", "lund", "--backend", "faiss-ivfsq8").exit_code
        == 0
    )
    with engine.connect() as conn:
        path = conn.execute(text("SELECT path FROM cell_indexes")).scalar_one()
    target = tmp_path / path / "ivf.faiss"
    raw = bytearray(target.read_bytes())
    raw[len(raw) // 3] ^= 0xFF
    target.write_bytes(bytes(raw))
    photo = shared_data() / "lund" / "images" / "02.jpg"
    answer = json.loads(cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json").stdout)
    assert any("does not match its checksum" in n and "rebuilt" in n for n in answer["notes"])
    with engine.connect() as conn:
        backend = conn.execute(text("SELECT backend FROM cell_indexes")).scalar_one()
    assert backend == "faiss-ivfsq8"  # rebuilt with the parameters it had
    assert math.isfinite(answer["estimate"]["lat"] or 0.0)
