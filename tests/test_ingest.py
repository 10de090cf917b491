"""Ingest on real photos: positions, features, idempotency, bad input, kill -9, concurrency."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from photos import bomb, copy_photos, manifest, photo, shared_data, truncated, with_gps
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.features.store import open_shard
from geolocate.ingest.pipeline import EXIT_SOME_FAILED, IngestOptions, extract_pending, ingest
from geolocate.workspace import Workspace

FAST = {"max_side": 512, "max_features": 300}


def at(engine: Engine, data: Path, collection: str = "c") -> Workspace:
    return Workspace(engine, data, collection)


def options(**kw: object) -> IngestOptions:
    return IngestOptions(**{"workers": 2, **FAST, **kw})  # type: ignore[arg-type]


def rows(engine: Engine, collection: str = "c") -> dict[str, dict[str, object]]:
    with engine.connect() as conn:
        result = conn.execute(
            text(
                "SELECT i.source_path, ST_Y(i.geom_wgs84) AS lat, ST_X(i.geom_wgs84) AS lon, "
                "i.n_features, i.status, i.width, i.height, i.content_hash, s.path AS shard, "
                "s.sha256, i.shard_offset FROM images i "
                "JOIN collections c ON c.id = i.collection_id "
                "LEFT JOIN feature_shards s ON s.id = i.shard_id WHERE c.name = :n"
            ),
            {"n": collection},
        )
        return {Path(r.source_path).name: r._asdict() for r in result}


def features_of(data_dir: Path, row: dict[str, object]) -> np.ndarray:
    shard = open_shard(data_dir, str(row["shard"]), str(row["sha256"]))
    start = int(row["shard_offset"])  # type: ignore[call-overload]
    return np.array(shard[start : start + int(row["n_features"])])  # type: ignore[call-overload]


@pytest.mark.slow
def test_lund_folder_positions_match_the_manifest(engine: Engine, tmp_path: Path) -> None:
    summary = ingest(
        Workspace(engine, tmp_path, "c"), [shared_data() / "lund" / "images"], options()
    )
    truth = manifest("lund")
    assert summary.ingested == len(truth) == 29 and summary.failures == []
    stored = rows(engine)
    assert set(stored) == set(truth)
    for name, row in stored.items():
        assert row["lat"] == pytest.approx(float(truth[name]["lat"]), abs=1e-6)
        assert row["lon"] == pytest.approx(float(truth[name]["lon"]), abs=1e-6)
        assert row["status"] == "ready" and 0 < int(row["n_features"]) <= 300  # type: ignore[call-overload]
        assert (row["width"], row["height"]) == (1024, 768)
        assert features_of(tmp_path, row)["x"].max() < 512
    with engine.connect() as conn:
        srid = conn.execute(text("SELECT srid FROM collections WHERE name = 'c'")).scalar_one()
        stats = conn.execute(text("SELECT * FROM collection_stats WHERE name = 'c'")).one()
    assert srid == 32633  # Lund lies in UTM zone 33N
    assert (stats.n_images, stats.n_ready, stats.n_ingest_failures) == (29, 29, 0)
    assert stats.n_features == sum(int(r["n_features"]) for r in stored.values())  # type: ignore[call-overload]


@pytest.mark.slow
def test_brighton_large_drone_photos(engine: Engine, tmp_path: Path) -> None:
    names = ["DJI_0018.JPG", "DJI_0019.JPG", "DJI_0020.JPG"]
    src = copy_photos("brighton", tmp_path / "in", names)
    summary = ingest(at(engine, tmp_path), src, options(max_side=1024))
    assert summary.ingested == 3
    truth = manifest("brighton")
    for name, row in rows(engine).items():
        assert row["lat"] == pytest.approx(float(truth[name]["lat"]), abs=1e-6)
        assert row["lon"] == pytest.approx(float(truth[name]["lon"]), abs=1e-6)
        assert (row["width"], row["height"]) == (4000, 2250)
        assert features_of(tmp_path, row)["x"].max() < 1024


@pytest.mark.slow
def test_reingest_is_a_no_op(engine: Engine, tmp_path: Path) -> None:
    src = copy_photos("lund", tmp_path / "in", ["01.jpg", "03.jpg", "05.jpg"])
    assert ingest(at(engine, tmp_path), [tmp_path / "in"], options()).ingested == 3
    before = rows(engine)
    again = ingest(at(engine, tmp_path), [tmp_path / "in"], options())
    assert (again.ingested, again.present, again.failures) == (0, 3, [])
    assert rows(engine) == before
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM feature_shards")).scalar_one() == 1
    assert len(src) == 3


@pytest.mark.slow
def test_bad_files_are_skipped_reported_and_stored(engine: Engine, tmp_path: Path) -> None:
    folder = tmp_path / "in"
    good = copy_photos("lund", folder, ["01.jpg", "03.jpg"])
    truncated(photo("lund", "05.jpg"), folder / "truncated.jpg")
    (folder / "empty.jpg").write_bytes(b"")
    (folder / "notes.jpg").write_text("this is not a photo")
    bomb(folder / "bomb.png")
    with_gps(photo("lund", "07.jpg"), folder / "no-gps.jpg", None, None)
    with_gps(photo("lund", "07.jpg"), folder / "out-of-range.jpg", 95.0, 13.0)
    with_gps(photo("lund", "07.jpg"), folder / "null-island.jpg", 0.0, 0.0)
    (folder / "dangling.jpg").symlink_to(folder / "gone.jpg")
    (folder / "copy-of-01.jpg").write_bytes(good[0].read_bytes())

    summary = ingest(at(engine, tmp_path), [folder], options())
    reasons = {Path(p).name: e.reason for p, e in summary.failures}
    assert reasons == {
        "truncated.jpg": "truncated",
        "empty.jpg": "empty",
        "notes.jpg": "not-an-image",
        "bomb.png": "too-large",
        "no-gps.jpg": "no-gps",
        "out-of-range.jpg": "bad-gps",
        "null-island.jpg": "null-island",
        "dangling.jpg": "unreadable",
    }
    for path, error in summary.failures:
        assert path in str(error)  # every message names its file
    assert summary.ingested == 2 and summary.exit_code == EXIT_SOME_FAILED
    assert [Path(p).name for p, _ in summary.duplicates] == ["copy-of-01.jpg"]
    assert set(rows(engine)) == {"01.jpg", "03.jpg"}
    with engine.connect() as conn:
        stored = {
            r[0]: r[1] for r in conn.execute(text("SELECT path, reason FROM ingest_failures"))
        }
    assert {Path(p).name: r for p, r in stored.items()} == reasons

    # Fixing a file and re-running ingests it and clears its failure; the rest stays.
    (folder / "empty.jpg").write_bytes(photo("lund", "09.jpg").read_bytes())
    again = ingest(at(engine, tmp_path), [folder], options())
    assert again.ingested == 1 and "empty.jpg" in rows(engine)
    with engine.connect() as conn:
        left = set(conn.execute(text("SELECT path FROM ingest_failures")).scalars())
    assert str(folder / "empty.jpg") not in left and len(left) == len(reasons) - 1


@pytest.mark.slow
def test_manifest_rows_are_checked_line_by_line(engine: Engine, tmp_path: Path) -> None:
    folder = tmp_path / "set"
    copy_photos("lund", folder / "images", ["01.jpg", "03.jpg"])
    outside = tmp_path / "elsewhere.jpg"
    outside.write_bytes(photo("lund", "05.jpg").read_bytes())
    (folder / "manifest.csv").write_text(
        "path,lat,lon,heading\n"
        "images/01.jpg,55.70,13.20,90\n"  # manifest position wins over EXIF
        "images/03.jpg,north,13.2\n"  # line 3: not a number
        "images/04.jpg,55.7\n"  # line 4: missing column
        "../elsewhere.jpg,55.7,13.2\n"  # line 5: outside the manifest folder
        "images/missing.jpg,55.7,13.2\n"  # line 6: no such file
    )
    summary = ingest(at(engine, tmp_path), [folder / "manifest.csv"], options())
    messages = sorted(str(e) for _, e in summary.failures)
    assert any("manifest.csv:3: lat 'north' is not a number" in m for m in messages)
    assert any("manifest.csv:4: row has fewer columns" in m for m in messages)
    assert any("manifest.csv:5: ../elsewhere.jpg leads outside" in m for m in messages)
    assert any("missing.jpg: file not found" in m for m in messages)
    stored = rows(engine)
    assert set(stored) == {"01.jpg"}
    assert (stored["01.jpg"]["lat"], stored["01.jpg"]["lon"]) == (55.70, 13.20)

    allowed = ingest(
        Workspace(engine, tmp_path, "c"), [folder / "manifest.csv"], options(allow_outside=True)
    )
    assert allowed.ingested == 1 and "elsewhere.jpg" in rows(engine)


@pytest.mark.slow
def test_positions_only_then_extract_later(engine: Engine, tmp_path: Path) -> None:
    folder = tmp_path / "set"
    copy_photos("lund", folder, ["01.jpg", "03.jpg"])
    (folder / "manifest.csv").write_text(
        "path,lat,lon\n01.jpg,55.6981667,13.1953889\n03.jpg,55.6982639,13.1951389\n"
        "later.jpg,55.6983,13.1950\n"
    )
    summary = ingest(
        Workspace(engine, tmp_path, "c"), [folder / "manifest.csv"], options(positions_only=True)
    )
    assert summary.ingested == 3 and summary.failures == []
    stored = rows(engine)
    assert {r["status"] for r in stored.values()} == {"registered"}
    assert stored["later.jpg"]["content_hash"] is None and stored["01.jpg"]["content_hash"]
    again = ingest(
        Workspace(engine, tmp_path, "c"), [folder / "manifest.csv"], options(positions_only=True)
    )
    assert (again.ingested, again.present) == (0, 3)

    (folder / "later.jpg").write_bytes(photo("lund", "05.jpg").read_bytes())
    extracted = extract_pending(at(engine, tmp_path), options())
    assert extracted.ingested == 3
    stored = rows(engine)
    assert {r["status"] for r in stored.values()} == {"ready"}
    assert stored["later.jpg"]["content_hash"] is not None
    assert stored["later.jpg"]["lat"] == pytest.approx(55.6983)  # registered position kept


def _cli(url: URL, data_dir: Path, *args: str) -> list[str]:
    script = Path(sys.executable).with_name("geolocate")
    return [
        str(script),
        "--database-url",
        url.render_as_string(hide_password=False),
        "--data-dir",
        str(data_dir),
        "ingest",
        "-q",
        "--max-side",
        "512",
        "--max-features",
        "300",
        *args,
    ]


@pytest.mark.slow
def test_kill_9_then_rerun_equals_an_uninterrupted_run(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    source = shared_data() / "lund" / "images"
    data = tmp_path / "data"
    proc = subprocess.Popen(
        _cli(db_url, data, str(source), "-c", "killed", "--workers", "1", "--batch-size", "3")
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(rows(engine, "killed")) < 6:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = len(rows(engine, "killed"))
    assert 6 <= partial < 29, "the kill should land mid-run"

    rerun = subprocess.run(
        _cli(db_url, data, str(source), "-c", "killed", "--json"), capture_output=True, text=True
    )
    assert rerun.returncode == 0, rerun.stderr
    reference = subprocess.run(
        _cli(db_url, data, str(source), "-c", "reference"), capture_output=True, text=True
    )
    assert reference.returncode == 0, reference.stderr

    killed, ref = rows(engine, "killed"), rows(engine, "reference")
    assert set(killed) == set(ref) and len(killed) == 29
    for name in ref:
        assert killed[name]["content_hash"] == ref[name]["content_hash"]
        assert np.array_equal(features_of(data, killed[name]), features_of(data, ref[name]))
    with engine.connect() as conn:
        referenced = set(conn.execute(text("SELECT path FROM feature_shards")).scalars())
        dupes = conn.execute(
            text(
                "SELECT count(*) FROM (SELECT 1 FROM images GROUP BY collection_id, content_hash "
                "HAVING count(*) > 1) d"
            )
        ).scalar_one()
    assert dupes == 0
    on_disk = {str(p.relative_to(data)) for p in (data / "features").rglob("*") if p.is_file()}
    assert on_disk == referenced  # the killed run's unreferenced shard was reclaimed


@pytest.mark.slow
def test_concurrent_ingest_of_overlapping_folders(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    names = sorted(manifest("lund"))
    root = tmp_path / "photos"
    copy_photos("lund", root / "a", names[:12])
    copy_photos("lund", root / "b", names[12:])
    data = tmp_path / "data"
    procs = [
        subprocess.Popen(
            _cli(db_url, data, str(root), "-c", "shared", "--workers", "1", "--batch-size", "4"),
            stderr=subprocess.PIPE,
        ),
        subprocess.Popen(
            _cli(
                db_url, data, str(root / "b"), "-c", "shared", "--workers", "1", "--batch-size", "4"
            ),
            stderr=subprocess.PIPE,
        ),
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=180)
        assert proc.returncode == 0, err.decode()
    stored = rows(engine, "shared")
    assert sorted(stored) == names
    assert len({r["content_hash"] for r in stored.values()}) == len(names)


@pytest.mark.slow
def test_cli_exit_code_and_report_for_partial_failure(db_url: URL, tmp_path: Path) -> None:
    folder = tmp_path / "in"
    copy_photos("lund", folder, ["01.jpg"])
    (folder / "empty.jpg").write_bytes(b"")
    data = tmp_path / "data"
    first = subprocess.run(
        _cli(db_url, data, str(folder), "-c", "p"), capture_output=True, text=True
    )
    assert first.returncode == EXIT_SOME_FAILED
    assert "failed (empty)" in first.stderr and "empty.jpg" in first.stderr
    report = subprocess.run(
        _cli(db_url, data, "--report", "-c", "p"), capture_output=True, text=True
    )
    assert report.returncode == 0 and "empty" in report.stdout
    assert "1 failure stored" in report.stdout
    unknown = subprocess.run(
        _cli(db_url, data, "--report", "-c", "nope"), capture_output=True, text=True
    )
    assert unknown.returncode == 1
    assert unknown.stderr == "error: collection 'nope' does not exist (known: p)\n"
    nothing = subprocess.run(
        _cli(db_url, data, str(tmp_path / "missing")), capture_output=True, text=True
    )
    assert nothing.returncode == 2 and "not a folder, a photo or a manifest" in nothing.stderr


def test_a_collection_keeps_one_set_of_sift_settings(engine: Engine, tmp_path: Path) -> None:
    from geolocate.errors import ConfigError

    copy_photos("lund", tmp_path / "a", ["01.jpg"])
    copy_photos("lund", tmp_path / "b", ["03.jpg"])
    ingest(at(engine, tmp_path), [tmp_path / "a"], options())
    with engine.connect() as conn:
        params = conn.execute(text("SELECT feature_params FROM collections")).scalar_one()
    assert params == {"max_side": 512, "max_features": 300}
    with pytest.raises(ConfigError, match="made with max_side 512, max_features 300") as raised:
        ingest(at(engine, tmp_path), [tmp_path / "b"], options(max_side=1024))
    assert (raised.value.field, raised.value.value) == ("max_side", 1024)  # CLI: --max-side
    assert set(rows(engine)) == {"01.jpg"}


@pytest.mark.slow
def test_role_filter_takes_only_the_database_rows(engine: Engine, tmp_path: Path) -> None:
    lund = shared_data() / "lund"
    summary = ingest(at(engine, tmp_path), [lund / "manifest.csv"], options(role="db"))
    expected = {n for n, row in manifest("lund").items() if row["role"] == "db"}
    assert summary.ingested == len(expected) == 15
    assert set(rows(engine)) == expected
