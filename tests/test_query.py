"""Index build and localization end to end: real photos, real cells, real FLANN indexes."""

import json
import os
import shutil
from pathlib import Path

import pytest
from flow import cli, ingested, metres, prepared
from photos import bomb, manifest, shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.workspace import Workspace


def queries(set_name: str) -> list[tuple[Path, dict[str, str]]]:
    root = shared_data() / set_name
    return [
        (root / row["path"], row) for row in manifest(set_name).values() if row["role"] == "query"
    ]


@pytest.mark.slow
def test_lund_queries_land_within_30_m(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    with engine.connect() as conn:
        n_cells = conn.execute(text("SELECT count(*) FROM cell_stats")).scalar_one()
    assert n_cells > 1  # several overlapping cells are searched and pooled
    for photo, truth in queries("lund"):
        result = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain")
        assert result.exit_code == 0, result.output
        answer = json.loads(result.stdout)
        top = answer["results"][0]
        assert metres(top["lat"], top["lon"], float(truth["lat"]), float(truth["lon"])) <= 30
        assert answer["estimate"]["known"], answer["estimate"]
        assert len(answer["explain"]["cells_searched"]) == n_cells


@pytest.mark.slow
def test_brighton_queries_land_within_80_m(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "brighton", n_max=6)
    for photo, truth in queries("brighton"):
        answer = json.loads(
            cli(db_url, tmp_path, "query", str(photo), "-c", "brighton", "--json").stdout
        )
        top = answer["results"][0]
        assert metres(top["lat"], top["lon"], float(truth["lat"]), float(truth["lon"])) <= 80


@pytest.mark.slow
def test_prior_selects_cells_and_filters_results(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=4)
    photo, truth = queries("lund")[0]
    lat, lon = float(truth["lat"]), float(truth["lon"])
    everything = json.loads(
        cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain").stdout
    )
    near = json.loads(
        cli(
            db_url,
            tmp_path,
            "query",
            str(photo),
            "-c",
            "lund",
            "--json",
            "--explain",
            "--prior",
            f"{lat},{lon},20",
        ).stdout
    )
    searched = near["explain"]["cells_searched"]
    assert 0 < len(searched) < len(everything["explain"]["cells_searched"])
    with engine.connect() as conn:
        outside = (
            conn.execute(
                text(
                    "SELECT cell_id FROM cell_stats WHERE NOT ST_DWithin(centre, ST_Transform("
                    "ST_SetSRID(ST_MakePoint(:lon, :lat), 4326), 32633), radius_m + 20)"
                ),
                {"lat": lat, "lon": lon},
            )
            .scalars()
            .all()
        )
    assert outside and not set(outside) & set(searched)
    for r in near["results"]:  # post-filter: every result inside the prior circle
        assert metres(r["lat"], r["lon"], lat, lon) <= 20.5  # UTM vs local-plane metres
    box = f"{lon - 0.0005},{lat - 0.0003},{lon + 0.0005},{lat + 0.0003}"
    boxed = json.loads(
        cli(
            db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--prior-bbox", box
        ).stdout
    )
    assert boxed["results"]

    far = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--prior", "48.85,2.35,1000")
    assert far.exit_code == 0 and "covers no cell" in far.output

    # Priors far larger than the collection are clipped to it before the transform to its
    # UTM zone (which degenerates for them): one that holds it all is like no prior.
    world = tmp_path / "world.geojson"
    ring = [[-180, -85], [180, -85], [180, 85], [-180, 85], [-180, -85]]
    world.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    for large in (
        "--prior-bbox=-90,0,90,89",
        "--prior-bbox=-180,-90,180,90",
        f"--prior-geojson={world}",
    ):
        got = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain", large)
        answer = json.loads(got.stdout)
        assert answer["explain"]["cells_searched"] == everything["explain"]["cells_searched"]
        assert (answer["results"], answer["estimate"]) == (
            everything["results"],
            everything["estimate"],
        ), large

    # Invalid polygons (GEOS would throw deep in the cell search) are repaired by PostGIS and
    # said so: a bow tie through the photo's position, and two overlapping squares around it.
    d = 0.002
    bow = [[lon - d, lat - d], [lon + d, lat + d], [lon + d, lat - d], [lon - d, lat + d]]
    square = [[lon - d, lat - d], [lon + d, lat - d], [lon + d, lat + d], [lon - d, lat + d]]
    shifted = [[x + d / 2, y] for x, y in square]
    shapes = {
        "bowtie": {"type": "Polygon", "coordinates": [[*bow, bow[0]]]},
        "overlap": {
            "type": "MultiPolygon",
            "coordinates": [[[*square, square[0]]], [[*shifted, shifted[0]]]],
        },
    }
    for name, shape in shapes.items():
        path = tmp_path / f"{name}.geojson"
        path.write_text(json.dumps(shape))
        got = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain",
                  "--prior-geojson", str(path))  # fmt: skip
        assert got.exit_code == 0 and "Traceback" not in got.output, (name, got.output)
        answer = json.loads(got.stdout)
        assert any(
            f"the prior (GeoJSON {name}.geojson) is not a valid polygon" in n
            and "Self-intersection" in n
            for n in answer["notes"]
        ), (name, answer["notes"])
        assert answer["explain"]["cells_searched"] and answer["results"], name
        top = answer["results"][0]
        assert metres(top["lat"], top["lon"], lat, lon) <= 30, name


@pytest.mark.slow
def test_damaged_index_is_detected_and_rebuilt(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=100)
    with engine.connect() as conn:
        cell_id, path = conn.execute(text("SELECT cell_id, path FROM cell_indexes")).one()
    target = tmp_path / path / "flann.idx"
    raw = bytearray(target.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    target.write_bytes(bytes(raw))
    photo, _ = queries("lund")[0]
    result = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json")
    assert result.exit_code == 0, result.output
    answer = json.loads(result.stdout)
    assert any("does not match its checksum" in n and "rebuilt" in n for n in answer["notes"])
    assert answer["results"]
    with engine.connect() as conn:
        new_path = conn.execute(
            text("SELECT path FROM cell_indexes WHERE cell_id = :c"), {"c": cell_id}
        ).scalar_one()
    assert new_path != path and not (tmp_path / path).exists()

    with engine.connect() as conn:
        statuses = set(conn.execute(text("SELECT index_status FROM cell_stats")).scalars())
    assert statuses == {"built"}
    with engine.connect() as conn:  # members as if the cell had changed (rolled back)
        conn.execute(text("UPDATE cell_indexes SET members_sha256 = 'x'"))
        assert set(conn.execute(text("SELECT index_status FROM cell_stats")).scalars()) == {"stale"}
        conn.execute(text("DELETE FROM cell_indexes"))
        assert set(conn.execute(text("SELECT index_status FROM cell_stats")).scalars()) == {
            "missing"
        }
        conn.rollback()

    shutil.rmtree(tmp_path / new_path)  # a missing folder is stale: index build restores it
    rebuilt = json.loads(cli(db_url, tmp_path, "index", "build", "-c", "lund", "--json").stdout)
    assert [r["reason"] for r in rebuilt] == ["index folder missing"]
    again = json.loads(cli(db_url, tmp_path, "index", "build", "-c", "lund", "--json").stdout)
    assert again == []  # nothing stale


@pytest.mark.slow
def test_missing_steps_and_bad_input_are_one_line_errors(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    photo, _ = queries("lund")[0]
    ingested(engine, db_url, tmp_path, "lund")
    no_cells = cli(db_url, tmp_path, "query", str(photo), "-c", "lund")
    assert no_cells.exit_code == 1 and "geolocate cells build" in no_cells.output
    assert cli(db_url, tmp_path, "cells", "build", "-c", "lund", "--n-max", "100").exit_code == 0
    no_index = cli(db_url, tmp_path, "query", str(photo), "-c", "lund")
    assert no_index.exit_code == 1 and "geolocate index build" in no_index.output
    assert cli(db_url, tmp_path, "index", "build", "-c", "lund").exit_code == 0
    bad_prior = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--prior", "55.7,13.2")
    assert bad_prior.exit_code == 2 and "LAT,LON,RADIUS_M" in bad_prior.output
    huge = bomb(tmp_path / "huge.png")
    too_large = cli(db_url, tmp_path, "query", str(huge), "-c", "lund")
    assert too_large.exit_code == 1 and "exceeds the 120 MP limit" in too_large.output
    assert "--max-pixels" not in too_large.output  # query has no such option
    not_photo = tmp_path / "notes.jpg"
    not_photo.write_text("hello")
    bad_photo = cli(db_url, tmp_path, "query", str(not_photo), "-c", "lund")
    assert bad_photo.exit_code == 1 and "not an image" in bad_photo.output
    # What is not a regular file says what it is (a FIFO would block the open for ever).
    fifo = tmp_path / "pipe.jpg"
    os.mkfifo(fifo)
    folder = tmp_path / "folder.jpg"
    folder.mkdir()
    for path, kind in ((fifo, "a named pipe (FIFO)"), (folder, "a folder")):
        got = cli(db_url, tmp_path, "query", str(path), "-c", "lund", "--prior-exif", "100")
        assert got.exit_code == 1 and f"{path}: is {kind}, not a photo file" in got.output
        assert "Traceback" not in got.output and "no such photo" not in got.output
    empty = tmp_path / "empty"
    empty.mkdir()
    none = cli(db_url, tmp_path, "query", "--batch", str(empty), "-c", "lund")
    assert none.exit_code == 2 and f"--batch {empty}: the folder holds no photo" in none.output


@pytest.mark.slow
def test_batch_json_lines_and_match_drawing(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=100)
    folder = tmp_path / "q"
    folder.mkdir()
    for photo, _ in queries("lund")[:3]:
        shutil.copyfile(photo, folder / photo.name)
    (folder / "broken.jpg").write_bytes(b"")
    result = cli(
        db_url,
        tmp_path,
        "query",
        "--batch",
        str(folder),
        "-c",
        "lund",
        "--json",
        "-o",
        str(tmp_path / "png"),
    )
    assert result.exit_code == 3  # one photo failed, the rest answered
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(lines) == 4 and sum("error" in line for line in lines) == 1
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 10_000 for p in pngs)
    # One photo with -o naming an existing folder: its PNG goes in it, as with --batch.
    photo, _ = queries("lund")[3]
    one = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "-o", str(tmp_path / "one"))
    assert one.exit_code == 0 and (tmp_path / "one").is_file(), one.output  # a new file
    (tmp_path / "folder").mkdir()
    got = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "-o", str(tmp_path / "folder"))
    assert got.exit_code == 0, got.output
    assert (tmp_path / "folder" / f"{photo.stem}.png").stat().st_size > 10_000


@pytest.mark.slow
def test_pooled_verification_stops_early_without_changing_the_answer(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """Each image is verified once, best-voted first; stopping early changes neither the
    ranked top nor the confidence, and the answers agree with the paper's per-cell order."""
    from geolocate.query.match import MatchParams
    from geolocate.query.pipeline import Localizer, QueryOptions

    prepared(engine, db_url, tmp_path, "lund", n_max=4)
    ws = Workspace(engine, tmp_path, "lund")
    every_cell = MatchParams(preselect=0)  # verification alone: the same cells in each arm
    arms = {
        "early stop": QueryOptions(top=3, match=every_cell),
        "exhaustive": QueryOptions(top=3, exhaustive=True, match=every_cell),
        "per cell": QueryOptions(top=3, verify="per-cell", match=every_cell),
    }
    localizers = {name: Localizer(ws, options) for name, options in arms.items()}
    verified = {name: 0 for name in arms}
    offered = overlap = 0
    for photo, _truth in queries("lund"):
        got = {name: loc.localize(photo) for name, loc in localizers.items()}
        stop, full, paper = got["early stop"], got["exhaustive"], got["per cell"]
        assert [(r.image_id, r.inliers) for r in stop.ranked] == [
            (r.image_id, r.inliers) for r in full.ranked
        ], photo.name
        assert stop.estimate.confidence == full.estimate.confidence, photo.name
        assert stop.ranked[0].image_id == paper.ranked[0].image_id, photo.name
        assert stop.estimate.known == paper.estimate.known, photo.name
        for name, result in got.items():
            verified[name] += result.ransac_runs
        per_cell = [i for found in stop.per_cell.values() for i, _ in found]
        offered += len(per_cell)
        overlap += len(per_cell) - len(set(per_cell))
    for loc in localizers.values():
        loc.close()
    assert overlap > 0, "the cells overlap, so images are offered by several cells"
    # each image once (at most the distinct images offered); Lund's images all lie within
    # 100 m of each other, so no rival bounds the rest and nothing may be skipped here (the
    # small demo city in test_demo.py sees early stops)
    assert verified["early stop"] <= verified["exhaustive"] <= offered - overlap
    assert verified["exhaustive"] < verified["per cell"] == offered


def test_coarse_index_is_built_searched_first_and_rebuilt_for_new_cells(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """`index build` builds the coarse index beside the cells; a query without a prior
    then searches only the cells of its best images, with the answer of every cell. Without
    one (an older build, or baseline sets pruned) the query says so and searches every
    cell, until `index build` builds it again."""
    prepared(engine, db_url, tmp_path, "lund", n_max=1)
    with engine.connect() as conn:
        n_cells = conn.execute(
            text("SELECT n_cells FROM cell_sets WHERE id = current_cell_set(1)")
        ).scalar_one()
        coarse_sets = conn.execute(
            text("SELECT count(*) FROM cell_sets WHERE params->'baseline' ? 'coarse_for'")
        ).scalar_one()
    assert n_cells >= 8 and coarse_sets == 1
    photo, truth = queries("lund")[0]

    def ask(*extra: str) -> tuple[dict, str]:  # type: ignore[type-arg]
        done = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", "--explain",
                   *extra)  # fmt: skip
        assert done.exit_code == 0, done.output
        return json.loads(done.stdout), done.stderr

    narrowed, said = ask()
    every, _ = ask("--preselect", "0")
    assert "coarse index" not in said
    assert 0 < len(narrowed["explain"]["cells_searched"]) < n_cells
    assert len(every["explain"]["cells_searched"]) == n_cells
    assert narrowed["results"][0]["image_id"] == every["results"][0]["image_id"]
    top = narrowed["results"][0]
    assert metres(top["lat"], top["lon"], float(truth["lat"]), float(truth["lon"])) <= 30

    with engine.begin() as conn:
        conn.execute(text("DELETE FROM cell_sets WHERE purpose = 'baseline'"))
    unnarrowed, said = ask()
    assert said.count("has no coarse index") == 1, said
    assert len(unnarrowed["explain"]["cells_searched"]) == n_cells
    assert unnarrowed["results"] == every["results"]
    built = cli(db_url, tmp_path, "index", "build", "-c", "lund")
    assert built.exit_code == 0 and "coarse index: cell" in built.stderr, built.output
    again, said = ask()
    assert "coarse index" not in said
    assert again["results"] == narrowed["results"]
