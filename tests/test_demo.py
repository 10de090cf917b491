"""geolocate demo: the README's main job, end to end at the reduced size CI runs."""

import csv
import json
from pathlib import Path

import pytest
from flow import cli, metres
from photos import shared_data
from PIL import Image
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace

WITHIN_80M = 5  # of the small city's 13 queries with true matches: measured 5 (the build is seeded)


def counts(engine: Engine) -> tuple[int, ...]:
    with engine.connect() as conn:
        return tuple(
            conn.execute(
                text(
                    "SELECT (SELECT count(*) FROM images), (SELECT count(*) FROM cell_sets), "
                    "(SELECT count(*) FROM cell_indexes), (SELECT count(*) FROM feature_shards)"
                )
            ).one()
        )


def queries_of_the_city(
    engine: Engine, db_url: URL, data: Path, collection: str, city: Path
) -> None:
    """The city the demo built, queried as a user would: ``query --batch`` lands a share of
    the hard synthetic queries (occluders, blur, other focal lengths, city-wide repeated
    facades), and early stopping changes no answer.

    Run on the demo's own catalogue rather than a city of its own: rendering, ingesting and
    indexing the same 240 images twice cost CI about 100 s.
    """
    with open(city / "manifest.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["role"] == "query" and r["matches"]]
    batch = data / "queries.txt"
    batch.write_text("".join(f"{city / r['path']}\n" for r in rows))
    result = cli(
        db_url, data, "query", "--batch", str(batch), "-c", collection, "-k", "3", "--json",
        "--explain",
    )  # fmt: skip
    answers = {Path(a["photo"]).name: a for a in map(json.loads, result.stdout.splitlines())}
    assert len(answers) == len(rows) >= 10
    within = 0
    for r in rows:
        found = answers[Path(r["path"]).name].get("results") or []
        if (
            found
            and metres(found[0]["lat"], found[0]["lon"], float(r["lat"]), float(r["lon"])) <= 80
        ):
            within += 1
    assert within >= WITHIN_80M, f"{within} of {len(rows)} queries localized within 80 m"

    # Early stopping (what query does) skips candidates that cannot change the answer: the
    # same ranked top and confidence as verifying every candidate, with fewer RANSAC runs.
    full = Localizer(Workspace(engine, data, collection), QueryOptions(top=3, exhaustive=True))
    runs = {"stop": 0, "full": 0}
    for r in rows:
        stop, every = answers[Path(r["path"]).name], full.localize(city / r["path"])
        assert [(x["image_id"], x["score"]) for x in stop["results"]] == [
            (x.image_id, x.inliers) for x in every.ranked
        ]
        assert stop["estimate"]["confidence"] == every.estimate.confidence
        runs["stop"] += stop["explain"]["ransac_runs"]
        runs["full"] += every.ransac_runs
    full.close()
    assert runs["stop"] < runs["full"], runs


@pytest.mark.slow
@pytest.mark.timeout(1200)  # the longest test: 9 min on 2 cores under a load of 10-25
def test_small_demo_end_to_end_then_reused(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    out = tmp_path / "results"
    first = cli(db_url, tmp_path, "demo", "--small", "-o", str(out), "--json")
    assert first.exit_code == 0, first.output
    result = json.loads(first.stdout)
    assert list(result["runs"]) == ["no prior", "prior 200 m"]
    for name in ("cell_sizes", "cell_map", "recall_at_k", "precision_at_k", "coverage"):
        png = out / f"{name}.png"
        assert png.stat().st_size > 5_000 and Image.open(png).size[0] > 300, name
    matches = sorted(out.glob("match_*.png"))
    assert len(matches) == 2 and all(Image.open(m).size[0] > 600 for m in matches)
    assert "<table" in (out / "report" / "index.html").read_text()

    # precision@k by hand from the CSV: queries whose true matches are known, a match in top k
    summary = result["summaries"]["no prior"]
    with open(out / "run-no-prior" / "queries.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == summary["n_queries"] == 16
    known = [r for r in rows if r["matches_known"] == "1"]
    assert len(known) == summary["n_with_matches"] >= 10
    for k in summary["ks"]:
        found = sum("1" in r["top_is_match"].split(";")[:k] for r in known)
        assert summary["precision"][str(k)] == pytest.approx(found / len(known), rel=1e-14)
    assert summary["precision"]["50"] > 0.3, "the small city should localize some queries"

    queries_of_the_city(engine, db_url, tmp_path, result["collection"], Path(result["world"]))

    before = counts(engine)
    again = cli(db_url, tmp_path, "demo", "--small", "-o", str(out), "--json")
    assert again.exit_code == 0, again.output
    assert {"world", "ingest", "cells", "indexes"} <= set(json.loads(again.stdout)["reused"])
    assert counts(engine) == before
    # In text, the files are named where they are under the output folder.
    text_run = cli(db_url, tmp_path, "demo", "--small", "-o", str(out), "-q")
    assert text_run.exit_code == 0, text_run.output
    listed = [line.strip() for line in text_run.stdout.splitlines() if line.startswith("  ")]
    assert "report/index.html" in listed and "cell_map.png" in listed
    assert all((out / name).is_file() for name in listed)


@pytest.mark.slow
def test_demo_on_a_folder_of_real_photos(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    lund = shared_data() / "lund"
    result = cli(db_url, tmp_path, "demo", "--data", str(lund), "--prior-m", "50", "--json")
    assert result.exit_code == 0, result.output
    done = json.loads(result.stdout)
    assert done["collection"] == "demo-lund"
    for summary in done["summaries"].values():
        assert summary["n_queries"] == 14 and summary["recall"]["1"] >= 0.9
    with engine.connect() as conn:
        roles = conn.execute(
            text("SELECT count(*) FROM images i JOIN collections c ON c.id = i.collection_id "
                 "WHERE c.name = 'demo-lund'")
        ).scalar_one()  # fmt: skip
    assert roles == 15  # only the manifest's db rows are ingested

    bad = cli(db_url, tmp_path, "demo", "--data", str(tmp_path))
    assert bad.exit_code == 2 and "manifest.csv" in bad.output
