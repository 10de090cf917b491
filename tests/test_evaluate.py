"""geolocate evaluate: real photos, real indexes; numbers checked by hand against the CSV."""

import csv
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from flow import cli, prepared, runner
from photos import copy_photos, shared_data
from PIL import Image
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.cli import app
from geolocate.errors import ConfigError
from geolocate.evaluate import forecast
from geolocate.evaluate.metrics import Hit, Outcome, coverage_curve, metres, precision_at, recall_at
from geolocate.evaluate.runner import simulated_prior
from geolocate.evaluate.truth import QueryCase, load_queries

KS = [1, 2, 5]


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def by_hand(rows: list[dict[str, str]], within: float, min_confidence: float) -> dict[str, float]:
    """The summary recomputed from the per-query CSV alone."""
    out: dict[str, float] = {}
    for k in KS:
        hits = 0
        for r in rows:
            distances = [float(d) for d in r["top_distances_m"].split(";") if d]
            hits += any(d <= within for d in distances[:k])
        out[f"recall@{k}"] = hits / len(rows)
    errors = [float(r["error_m"]) for r in rows if r["error_m"]]
    out["median"] = float(np.median(errors))
    out["p90"] = float(np.percentile(errors, 90))
    answered = [r for r in rows if r["error_m"] and float(r["confidence"]) >= min_confidence]
    out["answered"] = len(answered) / len(rows)
    out["answered_precision"] = sum(float(r["error_m"]) <= within for r in answered) / len(answered)
    return out


@pytest.mark.slow
def test_lund_run_matches_a_hand_computation_and_is_stored(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    # 5 m is tighter than Lund's GPS spread, so the measures are not all 100%.
    result = cli(
        db_url, tmp_path, "evaluate", "-c", "lund", "--queries", str(shared_data() / "lund"),
        "--within", "5", "-k", "1,2,5", "--min-confidence", "0.9", "--plots", "-o",
        str(tmp_path / "plots"), "--label", "tight", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    rows = read_csv(Path(summary["out_dir"]) / "queries.csv")
    assert len(rows) == summary["n_queries"] == 14
    expected = by_hand(rows, 5.0, 0.9)
    for k in KS:
        assert summary["recall"][str(k)] == pytest.approx(expected[f"recall@{k}"], rel=1e-14)
    assert 0 < summary["recall"]["1"] < 1, "a 5 m bar should split the Lund queries"
    assert summary["recall"]["1"] <= summary["recall"]["2"] <= summary["recall"]["5"]
    assert summary["error_median_m"] == pytest.approx(expected["median"], rel=1e-14)
    assert summary["error_p90_m"] == pytest.approx(expected["p90"], rel=1e-14)
    assert summary["answered"] == pytest.approx(expected["answered"], rel=1e-14)
    assert summary["answered_precision"] == pytest.approx(expected["answered_precision"], rel=1e-14)
    assert summary["precision"] is None  # the Lund manifest lists no true matches
    # Each CSV error is the geodesic distance from the estimate to the truth.
    for r in rows:
        est = float(r["est_lat"]), float(r["est_lon"])
        assert float(r["error_m"]) == round(
            metres(*est, float(r["truth_lat"]), float(r["truth_lon"])), 2
        )

    for name in ("recall_at_k.png", "coverage.png"):
        png = tmp_path / "plots" / name
        assert png.stat().st_size > 5_000
        assert Image.open(png).size[0] > 300

    with engine.connect() as conn:
        run = conn.execute(
            text("SELECT id, label, n_queries, params, summary, code_version FROM evaluation_runs")
        ).one()
        stored = conn.execute(
            text("SELECT count(*), count(error_m) FROM evaluation_queries WHERE run_id = :r"),
            {"r": run.id},
        ).one()
    assert run.id == summary["run"] and run.label == "tight" and run.n_queries == 14
    assert run.params["within_m"] == 5.0 and run.params["prior"] == "none"
    assert run.summary["recall"] == pytest.approx(summary["recall"], rel=1e-14)
    assert run.code_version.startswith("0.")
    assert tuple(stored) == (14, len([r for r in rows if r["error_m"]]))

    # Two query processes give the same answers, query by query.
    parallel = cli(
        db_url, tmp_path, "evaluate", "-c", "lund", "--queries", str(shared_data() / "lund"),
        "--within", "5", "-k", "1,2,5", "--min-confidence", "0.9", "-j", "2", "--json",
    )  # fmt: skip
    assert parallel.exit_code == 0, parallel.output
    again = read_csv(Path(json.loads(parallel.stdout)["out_dir"]) / "queries.csv")
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in again] == [
        {k: v for k, v in r.items() if k != "seconds"} for r in rows
    ]

    # A run with a simulated prior; the runs are listed and compared side by side.
    second = cli(
        db_url, tmp_path, "evaluate", "-c", "lund", "--queries",
        str(shared_data() / "lund" / "manifest.csv"), "--prior", "truth:30", "--seed", "4",
        "--ablate", "-j", "2", "--json",
    )  # fmt: skip
    assert second.exit_code == 0, second.output
    with_prior = json.loads(second.stdout)
    priors = read_csv(Path(with_prior["out_dir"]) / "queries.csv")
    offsets = []
    for r in priors:
        found = re.search(r"of (\S+),(\S+)$", r["prior"])
        assert found is not None, r["prior"]
        lat, lon = map(float, found.groups())
        offsets.append(metres(lat, lon, float(r["truth_lat"]), float(r["truth_lon"])))
    assert max(offsets) <= 30.0 and min(offsets) > 0.0 and len(set(offsets)) == 14
    ablation = with_prior["extra"]["ablation"]
    assert list(ablation) == ["single cell", "pooled cells", "+ verification", "+ prior filter"]
    assert ablation["+ prior filter"]["recall"] == with_prior["recall"]

    listed = cli(db_url, tmp_path, "evaluate", "--list", "--json")
    listed_ids = [r["run"] for r in json.loads(listed.stdout)]
    assert listed_ids == [summary["run"], json.loads(parallel.stdout)["run"], with_prior["run"]]
    compared = cli(
        db_url, tmp_path, "evaluate", "--compare", str(summary["run"]), str(with_prior["run"])
    )
    assert compared.exit_code == 0, compared.output
    assert "truth:30" in compared.stdout and "tight" in compared.stdout
    assert "within 5 m @1" in compared.stdout and "within 80 m @1" in compared.stdout
    assert_compare_shows_paired_differences(
        db_url, tmp_path, summary["run"], json.loads(parallel.stdout)["run"], with_prior["run"]
    )


def assert_compare_shows_paired_differences(
    db_url: URL, data: Path, first: int, same: int, prior: int
) -> None:
    """--compare A B C: B - A and C - A beside the runs, with their paired intervals.

    B gave the same answers as A (two query processes), so every difference is 0 with a
    zero-width interval: "no significant difference". C has another --within (80 m), so
    only the measures named alike in both (errors, answered) are differenced.
    """
    listed = cli(db_url, data, "evaluate", "--compare", str(first), str(same), str(prior), "--json")
    assert listed.exit_code == 0, listed.output
    a, b, c = json.loads(listed.stdout)
    assert "difference" not in a
    assert b["difference"]["shared_queries"] == 14 and b["difference"]["only_other"] == 0
    for name, d in b["difference"]["measures"].items():
        assert (d["estimate"], d["low"], d["high"], d["significant"]) == (0, 0, 0, False), name
    assert "within 5 m @1" in b["difference"]["measures"]
    assert "within 5 m @1" not in c["difference"]["measures"]
    assert "error median" in c["difference"]["measures"]
    assert c["difference"]["measures"]["error median"]["unit"] == "m"
    assert a["intervals"]["recall"]["1"][0] <= a["recall"]["1"] <= a["intervals"]["recall"]["1"][1]

    table = runner.invoke(  # a wide terminal, so that no cell wraps
        app,
        ["--database-url", db_url.render_as_string(hide_password=False), "--data-dir", str(data),
         "evaluate", "--compare", str(first), str(same)],
        env={"COLUMNS": "300"},
    )  # fmt: skip
    assert table.exit_code == 0, table.output
    assert f"run {same} - run {first}" in table.stdout
    # the runs' own table, then the table of differences under it
    runs_row, diff_row = [line for line in table.stdout.splitlines() if "within 5 m @1 " in line]
    assert runs_row.count("% [") == 2
    assert "+0.0 pts [+0.0, +0.0] no significant difference" in diff_row
    assert "[low, high]: 95% Wilson interval" in table.stdout
    assert "paired bootstrap" in table.stdout

    alone = cli(db_url, data, "evaluate", "--compare", str(first))
    assert alone.exit_code == 2 and "two or more run ids" in alone.output


def test_folder_of_photos_uses_exif_and_skips_photos_without_gps(tmp_path: Path) -> None:
    photos = copy_photos("lund", tmp_path / "q", ["01.jpg", "02.jpg"])
    Image.open(photos[0]).save(tmp_path / "q" / "no_gps.jpg")  # Pillow drops the EXIF
    cases, skipped = load_queries(tmp_path / "q")
    assert [c.photo.name for c in cases] == ["01.jpg", "02.jpg"]
    assert all(c.matches is None for c in cases)
    assert len(skipped) == 1 and skipped[0].reason == "no-gps" and "no_gps.jpg" in str(skipped[0])


def test_names_that_are_not_utf8_and_fifos_are_refused_alone(tmp_path: Path) -> None:
    """Ingest's rules: a photo whose name is not UTF-8 (which the run could not store) or
    that is no regular file (a FIFO would block) is skipped with its reason; a manifest
    that is not UTF-8 is one line naming its line."""
    folder = tmp_path / "q"
    copy_photos("lund", folder, ["01.jpg", "02.jpg"])
    latin1 = folder / os.fsdecode(b"zz\xe9.jpg")
    latin1.write_bytes((folder / "01.jpg").read_bytes())
    os.mkfifo(folder / "pipe.jpg")
    cases, skipped = load_queries(folder)
    assert [c.photo.name for c in cases] == ["01.jpg", "02.jpg"]
    assert sorted((s.reason, str(s)) for s in skipped) == [
        ("file-name", f"{folder}/zz\\xe9.jpg: the file name is not UTF-8 text; rename it (e.g. "
         "with convmv -f latin1 -t utf8) and evaluate again"),
        ("not-a-file", f"{folder / 'pipe.jpg'}: is a named pipe (FIFO), not a photo file"),
    ]  # fmt: skip
    manifest = tmp_path / "m.csv"
    manifest.write_bytes(b"path,lat,lon\nq/01.jpg,55.69816,13.19538\nq/zz\xe9.jpg,55.7,13.2\n")
    with pytest.raises(ConfigError) as refused:
        load_queries(manifest)
    assert str(refused.value) == f"{manifest}:3: not UTF-8 text (save the manifest as UTF-8)"


def test_bad_arguments_are_one_line_errors(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    for args, needle in [
        (["--prior", "gps:30"], "truth:RADIUS_M"),
        (["--prior", "truth:-5"], "truth:RADIUS_M"),
        (["-k", "0,5"], "positive integers"),
        (["--queries", str(tmp_path / "absent")], "not a folder"),
        ([], "give --queries"),
        (["--compare", "98", "99"], "no evaluation run 98"),
    ]:
        if args and args[0] != "--queries" and args[0] != "--compare":
            args = [*args, "--queries", str(tmp_path)]
        result = cli(db_url, tmp_path, "evaluate", "-c", "none", *args)
        assert result.exit_code == 2, (args, result.output)
        assert needle in result.output and len(result.output.strip().splitlines()) == 1


def test_simulated_priors_are_uniform_in_the_disc_and_seeded() -> None:
    case = QueryCase(Path("q.jpg"), 55.7, 13.19)
    first = [simulated_prior(case, 100.0, seed=1, ordinal=i) for i in range(400)]
    again = [simulated_prior(case, 100.0, seed=1, ordinal=i) for i in range(400)]
    other = [simulated_prior(case, 100.0, seed=2, ordinal=i) for i in range(400)]
    assert first == again and first != other

    def offset(p: object) -> float:
        lon, lat = json.loads(p.geojson)["coordinates"]  # type: ignore[attr-defined]
        return metres(lat, lon, case.lat, case.lon)

    d = np.array([offset(p) for p in first])
    assert d.max() <= 100.0 and all(p.radius_m == 100.0 for p in first)
    # Uniform over the disc: half the centres lie beyond r/sqrt(2), a quarter within r/2.
    assert 0.42 < np.mean(d > 100 / np.sqrt(2)) < 0.58
    assert 0.19 < np.mean(d < 50) < 0.31


def _outcome(
    distances: list[float], matches: list[bool] | None, conf: float, err: float | None
) -> Outcome:
    hits = [
        Hit(
            i, i, f"db{i}.jpg", 0.0, 0.0, 50 - i, 60, d, None if matches is None else matches[i - 1]
        )
        for i, d in enumerate(distances, 1)
    ]
    return Outcome(
        "q.jpg", 0.0, 0.0, None, hits, None if err is None else 0.0, None if err is None else 0.0,
        err, conf, conf >= 0.5, 1.0, 3, matches is not None and any(matches),
    )  # fmt: skip


def test_measures_on_outcomes_made_by_hand() -> None:
    outcomes = [
        _outcome([10, 500, 20], [True, False, True], 0.9, 10),  # right at 1
        _outcome([300, 70], [False, True], 0.6, 300),  # right at 2, estimate wrong
        _outcome([], [False], 0.0, None),  # nothing found; its matches unknown to the db
        _outcome([900], None, 0.2, 900),  # no ground-truth matches
    ]
    assert recall_at(outcomes, 1, 80) == 0.25
    assert recall_at(outcomes, 2, 80) == 0.5
    assert recall_at(outcomes, 2, 50) == 0.25
    assert precision_at(outcomes, 1) == 0.5  # 2 queries with known matches
    assert precision_at(outcomes, 2) == 1.0
    # thresholds 0.9, 0.6, 0.2: coverage 1/4, 2/4, 3/4; precision 1, 1/2, 1/3
    assert coverage_curve(outcomes, 80) == [(0.9, 0.25, 1.0), (0.6, 0.5, 0.5), (0.2, 0.75, 1 / 3)]


def test_the_report_says_how_many_right_answers_any_threshold_could_answer() -> None:
    # Scores 0.9 0.8 0.7 0.6 0.1: right, right, wrong, right, right.
    outcomes = [_outcome([10], None, c, e) for c, e in
                [(0.9, 5), (0.8, 5), (0.7, 500), (0.6, 5), (0.1, 5)]]  # fmt: skip
    curve = coverage_curve(outcomes, 80)
    assert forecast.best_right_answered(curve, 5, 0.95) == 2  # above the wrong one
    assert forecast.best_right_answered(curve, 5, 0.85) == 2  # 3 of 4 at 0.6 is too few
    assert forecast.best_right_answered(curve, 5, 0.8) == 4  # 4 of 5: every one
    assert forecast.best_right_answered(curve[:1], 5, 1.01) == 0

    section = forecast.confidence_section(outcomes, 80, 0.5, None)["curve"]
    assert (section["right"], section["right_answered"], section["best_right_answered"]) == (
        4, 3, 2)  # fmt: skip
    rows = dict(forecast.rows({"confidence": {"calibration": None, "curve": section}}, 5))
    assert rows["inlier-lead curve (known >= 0.50)"] == (
        "answered 80.0%, precision 75.0%, ECE "
        f"{section['ece']:.3f}; 3 of 4 right estimates answered (any threshold at >= 95% "
        "precision: at most 2)"
    )
