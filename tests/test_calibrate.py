"""Self-calibration (issue 14): leave-one-out without leaks, the calibrated confidence in
queries, and evaluate's reliability and coverage sections. Real Lund photos, real PostGIS,
real SIFT and FLANN; the collection is prepared and calibrated once for the module."""

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from flow import cli, prepared
from photos import shared_data
from sqlalchemy.engine import URL

from geolocate.calibrate.stage import CalibrateOptions, CalibrationReport, calibrate
from geolocate.catalogue import calibrations, collections, images
from geolocate.database import make_engine
from geolocate.features.store import open_shard
from geolocate.query.calibrated import Calibration
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace

LUND = "lund"


@pytest.fixture(scope="module")
def lund(module_db_url: URL, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Workspace]:
    data = tmp_path_factory.mktemp("calib")
    engine = make_engine(module_db_url)
    prepared(engine, module_db_url, data, LUND, n_max=6)
    try:
        yield Workspace(engine, data, LUND)
    finally:
        engine.dispose()


@pytest.fixture(scope="module")
def calibrated(lund: Workspace) -> CalibrationReport:
    return calibrate(lund, CalibrateOptions(sample=15, place_out=1.0))


def _queries() -> list[Path]:
    root = shared_data() / LUND
    lines = (root / "manifest.csv").read_text().splitlines()[1:]
    return [root / line.split(",")[0] for line in lines if line.endswith(",query")]


@pytest.mark.slow
def test_query_says_once_that_the_collection_is_not_calibrated(
    lund: Workspace, module_db_url: URL, tmp_path: Path
) -> None:
    listing = tmp_path / "two.txt"
    listing.write_text("\n".join(str(p) for p in _queries()[:2]))
    result = cli(module_db_url, lund.data_dir, "query", "--batch", str(listing), "-c", LUND,
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert result.stderr.count("is not calibrated") == 1, result.stderr
    answers = [json.loads(line) for line in result.stdout.splitlines()]
    assert [a["estimate"]["calibrated"] for a in answers] == [False, False]


@pytest.mark.slow
def test_a_held_out_photo_is_never_among_its_own_candidates(
    lund: Workspace, calibrated: CalibrationReport
) -> None:
    with lund.engine.connect() as conn:
        collection = collections.require(conn, LUND)
        image = calibrations.sample(conn, collection.id, 1, seed=0)[0]
    shard = open_shard(lund.data_dir, image.shard_path)
    features = np.array(shard[image.shard_offset : image.shard_offset + image.n_features])
    localizer = Localizer(lund, QueryOptions(calibrated=False))
    try:
        itself = localizer.localize_features(features, "db photo")
        held_out = localizer.localize_features(features, "db photo", exclude=frozenset({image.id}))
    finally:
        localizer.close()
    assert itself.ranked[0].image_id == image.id  # without the exclusion it finds itself
    offered = {i for found in held_out.per_cell.values() for i, _ in found}
    assert image.id not in offered | set(held_out.verified)
    assert held_out.ranked and held_out.ranked[0].image_id != image.id

    # The stage: no answer saw its own photo; a place left out saw nothing within 80 m.
    answers = calibrated.answers
    assert len(answers) == 30 and sum(a.place_out for a in answers) == 15
    ids = {a.image_id for a in answers} | {c for a in answers for c in a.candidates}
    with lund.engine.connect() as conn:
        where = images.places(conn, sorted(ids), collection.srid)
    for a in answers:
        assert a.image_id not in a.candidates
        if a.place_out:
            me = where[a.image_id]
            assert all(math.hypot(where[c].x - me.x, where[c].y - me.y) > 80 for c in a.candidates)


@pytest.mark.slow
def test_calibrated_queries_and_evaluate_report_the_forecast(
    lund: Workspace, calibrated: CalibrationReport, module_db_url: URL, tmp_path: Path
) -> None:
    model = calibrated.model
    assert calibrated.version == 1 and 0 < model.threshold <= 1
    assert calibrated.summary["held_out_ece"] is not None

    photo = _queries()[0]
    result = cli(module_db_url, lund.data_dir, "query", str(photo), "-c", LUND, "--json",
                 "--explain")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "not calibrated" not in result.stderr
    answer = json.loads(result.stdout)
    est = answer["estimate"]
    assert est["calibrated"] is True
    p = Calibration.from_dict(model.as_dict()).probability(answer["explain"]["answer_features"])
    assert est["confidence"] == pytest.approx(p, abs=1e-4)
    assert est["known"] == (est["confidence"] >= model.threshold)
    assert answer["explain"]["curve_confidence"] is not None

    out = tmp_path / "run"
    manifest = shared_data() / LUND / "manifest.csv"
    run = cli(module_db_url, lund.data_dir, "evaluate", "-c", LUND, "--queries", str(manifest),
              "--json", "--plots", "-o", str(out))  # fmt: skip
    assert run.exit_code == 0, run.output
    summary = json.loads((out / "summary.json").read_text())
    conf = summary["extra"]["confidence"]
    assert conf["calibration"]["version"] == 1
    for score in ("calibrated", "curve"):
        assert 0 <= conf[score]["ece"] <= 1
        assert sum(b["n"] for b in conf[score]["bins"]) == 14
    cov = summary["extra"]["coverage"]
    # Every Lund query has a database photo within 30 m (the set's README).
    assert cov["n_answerable"] == 14 and max(cov["nearest_m"]) < 30
    assert cov["recall_answerable"]["1"] == summary["recall"]["1"]
    assert (out / "reliability.png").stat().st_size > 0
    assert (out / "nearest_db.png").stat().st_size > 0


def test_too_small_a_sample_is_refused_naming_the_flag(lund: Workspace, module_db_url: URL) -> None:
    result = cli(module_db_url, lund.data_dir, "calibrate", "-c", LUND, "--sample", "3")
    assert result.exit_code == 2
    assert "--sample must be at least 6 (got 3)" in result.output
