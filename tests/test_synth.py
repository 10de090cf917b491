"""The synthetic city: determinism, EXIF GPS, manifest ground truth, density, realism, CLI.

Real pixels and real SIFT throughout; worlds are small so the file runs in well under a
minute on two cores.
"""

import csv
import itertools
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import ExifTags, Image
from typer.testing import CliRunner

from geolocate.cli import app
from geolocate.synth import positions as positions_mod
from geolocate.synth.city import CityParams
from geolocate.synth.geo import EARTH_RADIUS_M
from geolocate.synth.layout import make_layout
from geolocate.synth.positions import density_per_km2, write_positions
from geolocate.synth.realism import far_pairs, near_pairs, pair_inliers, sift
from geolocate.synth.render import render
from geolocate.synth.textures import TextureCache

runner = CliRunner()
CITY = ["--images", "36", "--queries", "8"]


def run(*args: str) -> "typer.testing.Result":  # type: ignore[name-defined]  # noqa: F821
    return runner.invoke(app, list(args))


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def manifest(root: Path) -> list[dict[str, str]]:
    with (root / "manifest.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("city") / "a"
    result = run("synth", "city", str(out), *CITY, "--seed", "5", "--workers", "1")
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_same_seed_gives_identical_bytes_with_any_number_of_workers(
    city: Path, tmp_path: Path
) -> None:
    again = tmp_path / "b"
    result = run("synth", "city", str(again), *CITY, "--seed", "5", "--workers", "2")
    assert result.exit_code == 0, result.output
    a, b = tree(city), tree(again)
    assert len(a) == 36 + 8 + 3  # the photos, manifest.csv, world.json, roads.geojson
    assert a == b


@pytest.mark.slow
def test_another_seed_gives_another_city(city: Path, tmp_path: Path) -> None:
    other = tmp_path / "c"
    assert run("synth", "city", str(other), *CITY, "--seed", "6", "--workers", "1").exit_code == 0
    a, b = tree(city), tree(other)
    assert a.keys() == b.keys()
    assert a["manifest.csv"] != b["manifest.csv"]
    assert sum(a[k] != b[k] for k in a if k.endswith(".jpg")) == 44


def test_exif_gps_gives_the_manifest_position_back(city: Path) -> None:
    for row in manifest(city):
        with Image.open(city / row["path"]) as img:
            assert img.format == "JPEG"
            img.load()  # decodes completely
            gps = img.getexif().get_ifd(ExifTags.IFD.GPSInfo)
        g = ExifTags.GPS
        lat = sum(float(v) / 60**i for i, v in enumerate(gps[g.GPSLatitude]))
        lon = sum(float(v) / 60**i for i, v in enumerate(gps[g.GPSLongitude]))
        lat = -lat if gps[g.GPSLatitudeRef] == "S" else lat
        lon = -lon if gps[g.GPSLongitudeRef] == "W" else lon
        assert abs(lat - float(row["lat"])) < 1e-6
        assert abs(lon - float(row["lon"])) < 1e-6
        assert abs(float(gps[g.GPSImgDirection]) - float(row["heading"])) < 0.006


def test_manifest_and_world_describe_the_images(city: Path) -> None:
    rows = manifest(city)
    assert list(rows[0]) == ["path", "lat", "lon", "heading", "role", "matches"]
    db = [r for r in rows if r["role"] == "db"]
    queries = [r for r in rows if r["role"] == "query"]
    assert len(db) == 36 and len(queries) == 8
    db_paths = {r["path"] for r in db}
    for r in db:
        assert r["matches"] == ""
        with Image.open(city / r["path"]) as img:
            assert img.size == (640, 640)
    # 12 headings, 30 degrees apart, per sample point.
    first = [float(r["heading"]) for r in db[:12]]
    assert sorted(round((h - first[0]) % 360, 2) for h in first) == [30.0 * k for k in range(12)]
    world = json.loads((city / "world.json").read_text())
    kinds = {q["path"]: q["kind"] for q in world["queries"]}
    assert set(kinds.values()) <= {"street", "outside", "nothing"}
    matched = 0
    for q in queries:
        with Image.open(city / q["path"]) as img:
            assert img.size[0] * img.size[1] > 640 * 640  # queries are larger
        found = [p for p in q["matches"].split(";") if p]
        assert set(found) <= db_paths
        if kinds[q["path"]] == "outside":
            assert found == []
        for p in found:  # a shared facade is near both cameras
            d = next(r for r in db if r["path"] == p)
            assert _metres(q, d) < 300
        matched += bool(found)
    assert matched >= 3
    assert len(world["facades"]["rows"]) > 0 and world["cores"]


def _metres(a: dict[str, str], b: dict[str, str]) -> float:
    lat = math.radians(float(a["lat"]))
    dy = math.radians(float(a["lat"]) - float(b["lat"])) * EARTH_RADIUS_M
    dx = math.radians(float(a["lon"]) - float(b["lon"])) * EARTH_RADIUS_M * math.cos(lat)
    return math.hypot(dx, dy)


def test_positions_are_the_city_database_rows(city: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.csv"
    result = run("synth", "positions", str(out), "--count", "36", "--seed", "5")
    assert result.exit_code == 0, result.output
    db = [r for r in manifest(city) if r["role"] == "db"]
    with out.open(newline="") as fh:
        pos = list(csv.DictReader(fh))
    assert [(r["path"], r["lat"], r["lon"], r["heading"]) for r in db] == [
        (r["path"], r["lat"], r["lon"], r["heading"]) for r in pos
    ]


def test_positions_stream_in_chunks_identically(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_positions(tmp_path / "big.csv", 5000, seed=2)
    monkeypatch.setattr(positions_mod, "CHUNK_POINTS", 7)
    write_positions(tmp_path / "small.csv", 5000, seed=2)
    text = (tmp_path / "big.csv").read_bytes()
    assert text == (tmp_path / "small.csv").read_bytes()
    assert text.count(b"\n") == 5001


def test_image_density_differs_by_two_orders_of_magnitude(tmp_path: Path) -> None:
    out = tmp_path / "p.csv"
    layout = write_positions(out, 120_000, seed=4)
    urban, rural = density_per_km2(layout)
    assert urban / rural > 100
    # Measured on the written rows, in 1 km cells: the cells holding 85% of the images
    # (the cores) are >50x denser than the rest of the region.
    data = np.loadtxt(out, delimiter=",", skiprows=1, usecols=(1, 2))
    lat0 = data[:, 0].mean()
    y = np.radians(data[:, 0] - lat0) * EARTH_RADIUS_M
    x = np.radians(data[:, 1] - data[:, 1].mean()) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    half = layout.extent_m / 2
    counts, _, _ = np.histogram2d(
        x, y, bins=int(layout.extent_m // 1000), range=[[-half, half]] * 2
    )
    c = np.sort(counts.ravel())[::-1]
    k = int(np.searchsorted(np.cumsum(c), 0.85 * c.sum())) + 1
    assert (c[:k].mean()) / (c[k:].mean()) > 50


def test_density_contrast_is_a_parameter(tmp_path: Path) -> None:
    """--density-contrast C: images per km² in the towns over the countryside come out at C."""
    default = write_positions(tmp_path / "d.csv", 10_000, seed=4)
    urban, rural = density_per_km2(default)
    assert 150 < urban / rural < 220  # about 180 unless chosen
    for contrast in (20.0, 2000.0):
        layout = write_positions(tmp_path / "c.csv", 10_000, seed=4, density_contrast=contrast)
        urban, rural = density_per_km2(layout)
        assert urban / rural == pytest.approx(contrast, rel=0.1)
    assert (~layout.urban).sum() < (~default.urban).sum() / 5  # 2000: a nearly empty country
    # The CLI says it, and says when a contrast cannot be had with this many images.
    result = run("synth", "positions", str(tmp_path / "p.csv"), "--count", "10000",
                 "--density-contrast", "2000")  # fmt: skip
    assert result.exit_code == 0, result.output
    found = re.search(r"images per km²: (\d+) urban, ([\d.]+) rural", result.output)
    assert found is not None and 1800 < float(found[1]) / float(found[2]) < 2200
    bad = run("synth", "city", str(tmp_path / "x"), "--images", "36", "--density-contrast", "1e6")
    assert bad.exit_code == 2 and "--density-contrast 1e+06" in bad.output
    assert len(bad.output.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


@pytest.mark.slow
def test_views_a_few_metres_apart_match_and_far_views_do_not() -> None:
    world = CityParams(images=1200, seed=3).world()
    near = pair_inliers(world, near_pairs(world, 8))
    far = pair_inliers(world, far_pairs(world, 10), distinct=True)
    assert len(near) == 8 and len(far) >= 6
    assert np.median(near) >= 100, near
    assert np.median(far) <= 15, far
    assert np.median(near) > 8 * (np.median(far) + 5)


def test_rendering_follows_true_epipolar_geometry() -> None:
    """Matches between two views obey the F of the true camera poses, to about a pixel."""
    world = CityParams(images=1200, seed=3).world()
    cache = TextureCache()
    errors = []
    for ca, cb in near_pairs(world, 3):
        (ia, _), (ib, _) = render(world, ca, cache), render(world, cb, cache)
        (pa, da), (pb, db) = (sift(cv2.cvtColor(i, cv2.COLOR_RGB2GRAY)) for i in (ia, ib))
        knn = cv2.BFMatcher().knnMatch(da, db, k=2)
        good = [m for m, n in knn if m.distance < 0.7 * n.distance]
        p1, p2 = pa[[m.queryIdx for m in good]], pb[[m.trainIdx for m in good]]
        # F from the poses: x_b^T F x_a = 0 with F = K^-T [t]x R K^-1.
        Ra, Rb, K = ca.R(), cb.R(), ca.K()
        R = Rb @ Ra.T
        t = Rb @ (np.array([ca.x, ca.y, ca.z]) - np.array([cb.x, cb.y, cb.z]))
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        Ki = np.linalg.inv(K)
        F = Ki.T @ tx @ R @ Ki
        h1 = np.column_stack([p1, np.ones(len(p1))])
        h2 = np.column_stack([p2, np.ones(len(p2))])
        l2 = h1 @ F.T  # epipolar lines in b
        errors.extend(np.abs(np.sum(l2 * h2, axis=1)) / np.hypot(l2[:, 0], l2[:, 1]))
    assert len(errors) > 200
    assert np.median(errors) < 1.0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["city", "{out}", "--images", "-5"], "--images"),
        (["city", "{out}", "--queries", "-1"], "--queries"),
        (["city", "{out}", "--extent-km", "0"], "--extent-km"),
        (["city", "{out}", "--origin", "95,10"], "latitude"),
        (["city", "{out}", "--origin", "10,200"], "longitude"),
        (["city", "{out}", "--origin", "north"], "LAT,LON"),
        (["city", "{out}", "--images", "100000", "--extent-km", "0.5"], "too small"),
        (["positions", "{out}/p.csv", "--count", "-3"], "count"),
        (["positions", "{out}/p.csv", "--extent-km", "-1"], "--extent-km"),
        (["positions", "{out}/p.csv", "--origin", "-91,0"], "latitude"),
    ],
)
def test_bad_arguments_give_one_line_errors(tmp_path: Path, args: list[str], needle: str) -> None:
    result = run("synth", *(a.format(out=tmp_path / "o") for a in args))
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], result.output
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_non_empty_out_dir_needs_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "city"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    refused = run("synth", "city", str(out), "--images", "12", "--queries", "1", "--workers", "1")
    assert refused.exit_code == 2 and "--overwrite" in refused.output
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    args = ["synth", "city", str(out), "--images", "12", "--queries", "1", "--workers", "1"]
    assert run(*args, "--overwrite").exit_code == 0
    first = tree(out)
    assert run(*args, "--images", "24", "--overwrite").exit_code == 0  # a bigger run replaces it
    assert run(*args, "--overwrite").exit_code == 0  # and a smaller one leaves no stale images
    assert tree(out) == first
    assert (out / "notes.txt").read_text() == "mine"


def test_layout_has_exactly_the_points_asked_for() -> None:
    for n in (1, 5, 84, 2000):
        layout = make_layout(9, n)
        assert layout.n_points == n
        assert np.all(np.abs(layout.x) <= layout.extent_m / 2)
        assert np.all(np.abs(layout.y) <= layout.extent_m / 2)


def test_the_city_writes_the_roads_its_database_photos_stand_on(city: Path) -> None:
    roads = json.loads((city / "roads.geojson").read_text())
    origin = json.loads((city / "world.json").read_text())["origin"]
    lat0, lon0 = origin["lat"], origin["lon"]

    def local(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        x = np.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return np.column_stack([x, np.radians(lat - lat0) * EARTH_RADIUS_M])

    segments = []
    for feature in roads["features"]:
        assert feature["geometry"]["type"] == "LineString"
        xy = local(*np.array(feature["geometry"]["coordinates"]).T)
        segments += list(itertools.pairwise(xy))
    a, b = (np.array(s) for s in zip(*segments, strict=True))
    db = [r for r in manifest(city) if r["role"] == "db"]
    p = local(np.array([float(r["lon"]) for r in db]), np.array([float(r["lat"]) for r in db]))
    ab = b - a
    t = np.clip(((p[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
    gap = np.linalg.norm(p[:, None] - (a + t[..., None] * ab), axis=-1).min(axis=1)
    assert gap.max() < 1.0, gap.max()  # every sample point lies on a road (cm rounding)
