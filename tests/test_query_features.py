"""Asymmetric extraction: a query may take more features, from a larger image, than the
database stores; the database is untouched."""

import json
from pathlib import Path

from flow import cli, metres, prepared
from photos import manifest, shared_data
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace


def lund_queries() -> list[tuple[Path, dict[str, str]]]:
    root = shared_data() / "lund"
    return [(root / r["path"], r) for r in manifest("lund").values() if r["role"] == "query"]


def listed(db_url: URL, data: Path) -> dict[str, object]:
    shown = cli(db_url, data, "collections", "list", "--json")
    assert shown.exit_code == 0, shown.output
    found: dict[str, object] = json.loads(shown.stdout)[0]
    return found


def test_the_query_pays_for_more_features_and_the_database_stays(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    stored = listed(db_url, tmp_path)["n_features"]
    photo, truth = lund_queries()[3]

    def ask(*args: str) -> dict:  # type: ignore[type-arg]
        got = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain", *args)
        assert got.exit_code == 0, got.output
        answer: dict = json.loads(got.stdout)  # type: ignore[type-arg]
        top = answer["results"][0]
        assert metres(top["lat"], top["lon"], float(truth["lat"]), float(truth["lon"])) <= 80
        return answer

    base = ask()
    more = ask("--max-features", "3000", "--max-side", "2048")
    assert base["explain"]["features"] == 1000 and more["explain"]["features"] > 2000
    assert more["results"][0]["score"] > base["results"][0]["score"]  # more inliers found

    # The collection's own query setting, kept apart from the database's; 0 resets it.
    changed = cli(db_url, tmp_path, "collections", "set", "lund", "--query-max-features", "2000")
    assert changed.exit_code == 0, changed.output
    assert changed.output == "collection 'lund': queries max features 2,000\n"
    shown = listed(db_url, tmp_path)
    assert shown["query_params"] == {"max_features": 2000}
    assert shown["feature_params"] == {"max_side": 1024, "max_features": 1000}
    assert ask()["explain"]["features"] == 2000
    assert ask("--max-features", "1500")["explain"]["features"] == 1500  # the flag wins
    reset = cli(db_url, tmp_path, "collections", "set", "lund", "--query-max-features", "0")
    assert reset.output == "collection 'lund': queries as the database\n"
    assert listed(db_url, tmp_path)["query_params"] is None
    assert ask()["explain"]["features"] == 1000
    assert listed(db_url, tmp_path)["n_features"] == stored  # only the query paid

    bad = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--max-side", "10")
    assert bad.exit_code == 2
    assert "'--max-side'" in bad.output and "greater than or equal to 64" in bad.output


def test_query_keypoints_are_in_the_database_frame(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """A query extracted at another size is verified in the database's pixel frame, so
    RANSAC's 1.5 px threshold and the drawings mean one thing."""
    prepared(engine, db_url, tmp_path, "lund", n_max=15)
    photo, truth = lund_queries()[5]
    ws = Workspace(engine, tmp_path, "lund")
    with Localizer(ws, QueryOptions(max_side=512, max_features=1000)) as small:
        got = small.localize(photo)
    assert got.query_xy[:, 0].max() > 600  # keypoints of a 512 px image, in the 1024 frame
    est = got.estimate
    assert est.lat is not None and est.lon is not None
    assert metres(est.lat, est.lon, float(truth["lat"]), float(truth["lon"])) <= 80
