"""`geolocate evaluate --schemes`: dynamic vs fixed-radius vs single-cell sets, same queries."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from flow import cli, prepared
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.evaluate import fixed_match


def _positions(n: int, seed: int) -> fixed_match.Positions:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 5000, size=(8, 2))
    pts = centres[rng.integers(0, 8, n)] + rng.normal(0, 300, size=(n, 2))
    return fixed_match.Positions(
        np.arange(1, n + 1), pts[:, 0] + 400_000, pts[:, 1] + 6_000_000, rng.integers(50, 500, n)
    )


def test_fixed_totals_overlap_is_pi_over_2_at_default_spacing() -> None:
    """At spacing r·√2 a point lies in π/2 cells on average, whatever the radius."""
    pos = _positions(4000, 1)
    for radius in (150.0, 400.0, 900.0):
        total, n_cells = fixed_match.fixed_totals(pos, radius, radius * math.sqrt(2))
        assert abs(total / pos.n_features - math.pi / 2) < 0.15
        assert n_cells > 0


@pytest.mark.slow
def test_choose_fixed_matches_a_target_memory() -> None:
    pos = _positions(3000, 2)
    target = round(2.3 * pos.n_features)  # above the gap-free minimum (~pi/2)
    choice = fixed_match.choose_fixed(pos, target, 40, (200.0, 1600.0))
    assert choice.matched
    assert choice.spacing_m <= choice.radius_m * math.sqrt(2) + 1e-9
    total, n_cells = fixed_match.fixed_totals(pos, choice.radius_m, choice.spacing_m)
    assert (total, n_cells) == (choice.predicted_features, choice.predicted_cells)
    assert abs(total - target) <= fixed_match.MEMORY_TOLERANCE * target


def _query_csv(tmp_path: Path, n: int) -> Path:
    root = shared_data() / "lund"
    with open(root / "manifest.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["role"] == "query"][:n]
    path = tmp_path / "queries.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["path", "lat", "lon"])
        for r in rows:
            writer.writerow([root / r["path"], r["lat"], r["lon"]])
    return path


def _count(engine: Engine, sql: str) -> int:
    with engine.connect() as conn:
        return int(conn.execute(text(sql)).scalar_one())


@pytest.mark.slow
def test_schemes_on_lund(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    with engine.connect() as conn:
        dyn_id = conn.execute(text("SELECT current_cell_set(id) FROM collections")).scalar_one()
    queries = _query_csv(tmp_path, 4)
    args = ["evaluate", "-c", "lund", "--queries", str(queries), "-k", "1,5"]
    result = cli(db_url, tmp_path, *args, "--schemes", "dynamic,fixed,single", "--json")
    assert result.exit_code == 0, result.output
    runs = json.loads(result.stdout)
    assert [r["scheme"] for r in runs] == ["dynamic", "fixed", "single"]
    by = {r["scheme"]: r for r in runs}
    assert by["dynamic"]["cell_set_id"] == dyn_id
    assert len({r["cell_set_id"] for r in runs}) == 3
    assert all(r["n_queries"] == 4 for r in runs)

    with engine.connect() as conn:
        stored = conn.execute(
            text(
                "SELECT label, params->>'scheme' AS scheme, (params->>'cell_set_id')::int AS s, "
                "(params->>'total_features')::bigint AS f, (params->>'index_bytes')::bigint AS b "
                "FROM evaluation_runs ORDER BY id"
            )
        ).all()
        assert [(r.label, r.scheme, r.s) for r in stored] == [
            (s, s, by[s]["cell_set_id"]) for s in ("dynamic", "fixed", "single")
        ]
        assert all(r.f > 0 and r.b > 0 for r in stored)
        purposes = {
            int(r.id): r.purpose for r in conn.execute(text("SELECT id, purpose FROM cell_sets"))
        }
        assert purposes == {
            dyn_id: "serving",
            by["fixed"]["cell_set_id"]: "baseline",
            by["single"]["cell_set_id"]: "baseline",
        }
        # single: one cell holding every image of the collection
        single = conn.execute(
            text(
                "SELECT c.n_images, cardinality(m.image_ids) AS listed FROM cell_set_cells sc "
                "JOIN cells c ON c.id = sc.cell_id JOIN cell_member_lists m ON m.cell_id = c.id "
                "WHERE sc.set_id = :s"
            ),
            {"s": by["single"]["cell_set_id"]},
        ).all()
        n_images = conn.execute(text("SELECT count(*) FROM images")).scalar_one()
        assert [(r.n_images, r.listed) for r in single] == [(n_images, n_images)]
        # the fixed grid is one radius, at the dynamic set's memory (as predicted in numpy)
        fixed = by["fixed"]["set"]
        assert fixed["min_radius_m"] == fixed["max_radius_m"]
        col_id = conn.execute(text("SELECT id FROM collections")).scalar_one()
        pos = fixed_match.load_positions(conn, col_id)
    dyn_total = by["dynamic"]["set"]["total_features"]
    assert by["dynamic"]["set"]["indexed_features"] == dyn_total
    assert fixed["indexed_features"] == fixed["total_features"]
    assert abs(fixed["total_features"] - dyn_total) <= fixed_match.MEMORY_TOLERANCE * dyn_total
    params = fixed["set_params"]
    predicted, n_cells = fixed_match.fixed_totals(pos, params["radius_m"], params["spacing_m"])
    assert (predicted, n_cells) == (fixed["total_features"], fixed["n_cells"])
    assert by["single"]["set"]["total_features"] == pos.n_features < dyn_total

    # the baselines never become current: stats, cell_stats and plain queries use dynamic
    assert _count(engine, "SELECT DISTINCT set_id FROM cell_stats") == dyn_id
    stats = cli(db_url, tmp_path, "cells", "stats", "-c", "lund", "--json")
    assert stats.exit_code == 0, stats.output
    assert json.loads(stats.stdout)["set_id"] == dyn_id
    answer = cli(
        db_url, tmp_path, "query", _first_photo(queries), "-c", "lund", "--json", "--explain"
    )
    assert answer.exit_code == 0, answer.output
    searched = json.loads(answer.stdout)["explain"]["cells_searched"]
    assert len(searched) == by["dynamic"]["set"]["n_cells"]

    # a re-run reuses the sets: no new cell_sets, cells or indexes; three more runs
    counts = [_count(engine, f"SELECT count(*) FROM {t}") for t in ("cell_sets", "cell_indexes")]
    again = cli(db_url, tmp_path, *args, "--schemes", "fixed,single,dynamic", "--label", "r2")
    assert again.exit_code == 0, again.output
    assert "reusing baseline cell set" in again.output
    assert "total indexed features" in again.output and "features per image" in again.output
    assert [
        _count(engine, f"SELECT count(*) FROM {t}") for t in ("cell_sets", "cell_indexes")
    ] == counts
    with engine.connect() as conn:
        labels = conn.execute(
            text("SELECT label, (params->>'cell_set_id')::int FROM evaluation_runs ORDER BY id")
        ).all()
    assert [tuple(r) for r in labels[3:]] == [
        ("r2-fixed", by["fixed"]["cell_set_id"]),
        ("r2-single", by["single"]["cell_set_id"]),
        ("r2-dynamic", dyn_id),
    ]


def _first_photo(queries: Path) -> str:
    with open(queries, newline="") as handle:
        return next(csv.DictReader(handle))["path"]


def test_bad_scheme_is_refused(db_url: URL, tmp_path: Path) -> None:
    result = cli(
        db_url, tmp_path, "evaluate", "--queries", str(tmp_path), "--schemes", "dynamic,grid"
    )
    assert result.exit_code == 2
    want = "--schemes must be some of dynamic, fixed, single, ikdt:M, dkdt:M (got 'dynamic,grid')"
    assert want in result.output
