"""Collections that are not upright: the rotation filter relative to each image pair."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from flow import cli, metres, prepared
from photos import manifest, shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.query.match import MatchParams, dominant_rotation, wrap_angle
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace


def upright_of(engine: Engine, name: str) -> bool:
    with engine.connect() as conn:
        return bool(
            conn.execute(
                text("SELECT upright FROM collection_stats WHERE name = :n"), {"n": name}
            ).scalar_one()
        )


def test_the_dominant_rotation_of_a_pair_wraps_around_pi() -> None:
    rng = np.random.default_rng(0)
    # Pair 7: rotated by pi (half its rotations read near -pi), plus noise; pair 3: by 1 rad.
    turned = wrap_angle(np.pi + rng.normal(0, 0.05, 60))
    noise = rng.uniform(-np.pi, np.pi, 30)
    turn = np.concatenate([turned, noise, 1.0 + rng.normal(0, 0.05, 40)])
    ids = np.array([7] * 90 + [3] * 40)
    found = dominant_rotation(turn, ids, MatchParams.max_rotation)
    assert np.all(np.abs(wrap_angle(found[:90] - np.pi)) < 0.03)
    assert np.all(np.abs(found[90:] - 1.0) < 0.03)
    kept = np.abs(wrap_angle(turn - found)) <= MatchParams.max_rotation
    assert kept[:60].all() and kept[90:].all() and kept[60:90].mean() < 0.3


@pytest.mark.slow
def test_rotated_queries_are_found_when_the_collection_is_not_upright(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    ws = Workspace(engine, tmp_path, "lund")
    root = shared_data() / "lund"
    rows = [r for r in manifest("lund").values() if r["role"] == "query"][::2]  # 7 of 14
    turns = {"original": None, "90": cv2.ROTATE_90_CLOCKWISE, "180": cv2.ROTATE_180}
    photos: dict[str, list[Path]] = {name: [] for name in turns}
    for row in rows:
        source = root / row["path"]
        for name, code in turns.items():
            if code is None:
                photos[name].append(source)
                continue
            rotated = tmp_path / f"{name}-{source.name}"
            cv2.imwrite(str(rotated), cv2.rotate(cv2.imread(str(source)), code))
            photos[name].append(rotated)

    def recall(name: str) -> int:
        """Queries whose estimate lies within 80 m, under the collection's setting."""
        localizer = Localizer(ws, QueryOptions())
        try:
            found = [localizer.localize(p).estimate for p in photos[name]]
        finally:
            localizer.close()
        return sum(
            e.lat is not None and metres(e.lat, e.lon, float(r["lat"]), float(r["lon"])) <= 80
            for e, r in zip(found, rows, strict=True)
        )

    assert upright_of(engine, "lund")  # the default
    originals = recall("original")
    assert originals == len(rows)
    assert recall("90") <= len(rows) // 2  # upright filter: turned photos lose their matches

    changed = cli(db_url, tmp_path, "collections", "set", "lund", "--no-upright")
    assert changed.exit_code == 0 and changed.output == "collection 'lund': upright false\n"
    assert not upright_of(engine, "lund")
    for name in turns:  # relative to each pair: nothing lost, turned or not
        assert recall(name) >= originals, name


def test_drone_photos_suggest_no_upright_and_ingest_sets_it(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    folder = tmp_path / "drone"
    folder.mkdir()
    for name in ("DJI_0018.JPG", "DJI_0020.JPG"):
        shutil.copy(shared_data() / "brighton" / "images" / name, folder)
    first = cli(db_url, tmp_path / "data", "ingest", str(folder), "-c", "b", "--positions-only")
    assert first.exit_code == 0, first.output
    assert (
        "note: 2 photos say in their EXIF that a drone took them; if they look straight down "
        "or turn freely, match them without the upright assumption: "
        "geolocate collections set b --no-upright"
    ) in " ".join(first.output.split())
    assert upright_of(engine, "b")

    again = cli(db_url, tmp_path / "data", "ingest", str(folder), "-c", "b", "--no-upright")
    assert again.exit_code == 0, again.output
    assert not upright_of(engine, "b") and "drone took them" not in again.output
    listed = cli(db_url, tmp_path / "data", "collections", "list")
    assert "not upright" in listed.output
    nothing = cli(db_url, tmp_path / "data", "collections", "set", "b")
    assert nothing.exit_code == 2 and "give --upright or --no-upright" in nothing.output
