"""What a newcomer meets on one prepared Lund collection: streams, priors, pictures,
deprecated spellings. One catalogue for the module (ingest, cells, indexes take ~20 s)."""

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest
from flow import cli, prepared
from pgtools import create_database, database_url, drop_database, short_tmpdir
from photos import manifest, photo, shared_data
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.embedded import EmbeddedCluster

Lund = tuple[Engine, URL, Path]


@pytest.fixture(scope="module")
def lund(pg_cluster: EmbeddedCluster, template_db: str) -> Iterator[Lund]:
    name = create_database(pg_cluster, template=template_db)
    url = database_url(pg_cluster, name)
    engine = make_engine(url)
    data = short_tmpdir("gln-")
    try:
        prepared(engine, url, data, "lund", n_max=6)
        yield engine, url, data
    finally:
        engine.dispose()
        drop_database(pg_cluster, name)
        shutil.rmtree(data, ignore_errors=True)


def geolocate(url: URL, data: Path, *args: str, stdout: object = None) -> "Completed":
    """The real console script, as a shell runs it (stdout into a file if given)."""
    script = Path(sys.executable).with_name("geolocate")
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    argv = [str(script), "--database-url", url.render_as_string(hide_password=False)]
    return subprocess.run(
        [*argv, "--data-dir", str(data), *args],
        stdout=stdout or subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        timeout=300,
    )


Completed = subprocess.CompletedProcess[str]


def queries_csv(tmp_path: Path, n: int) -> Path:
    rows = [r for r in manifest("lund").values() if r["role"] == "query"][:n]
    csv = tmp_path / "q.csv"
    lines = [f"{shared_data() / 'lund' / r['path']},{r['lat']},{r['lon']}" for r in rows]
    csv.write_text("path,lat,lon\n" + "\n".join(lines) + "\n")
    return csv


# -- streams: results on stdout, progress on stderr


@pytest.mark.slow
def test_evaluate_into_a_file_holds_results_not_the_progress_bar(
    lund: Lund, tmp_path: Path
) -> None:
    _, url, data = lund
    with open(tmp_path / "out.txt", "w") as out:
        done = geolocate(
            url, data, "evaluate", "-c", "lund", "--queries", str(queries_csv(tmp_path, 3)),
            "-o", str(tmp_path / "run"), stdout=out,
        )  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "out.txt").read_text()
    assert "within 80 m @1" in text and "per-query CSV and summary in" in text
    assert "localizing queries" not in text and "3/3" not in text
    assert "localizing queries" in done.stderr and "3/3" in done.stderr  # the bar went there


@pytest.mark.slow
def test_ingest_json_pipes_into_json_tool(lund: Lund, tmp_path: Path) -> None:
    _, url, data = lund
    script = Path(sys.executable).with_name("geolocate")
    manifest_csv = shared_data() / "lund" / "manifest.csv"
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    piped = subprocess.run(
        f"{script} --database-url '{url.render_as_string(hide_password=False)}' "
        f"--data-dir {data} ingest {manifest_csv} -c lund --json | {sys.executable} -m json.tool",
        shell=True, capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert piped.returncode == 0, piped.stderr
    summary = json.loads(piped.stdout)
    assert summary["already_present"] == 15 and summary["skipped_by_role"] == {"query": 14}


@pytest.mark.slow
def test_index_build_with_nothing_to_do_draws_no_empty_bar(lund: Lund) -> None:
    _, url, data = lund
    done = geolocate(url, data, "index", "build", "-c", "lund")
    assert done.returncode == 0, done.stderr
    assert "0/0" not in done.stderr and "up to date" in done.stdout


@pytest.mark.slow
def test_batch_errors_go_to_stderr_naming_the_file_once(lund: Lund, tmp_path: Path) -> None:
    _, url, data = lund
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "bad.jpg").write_text("not a photo")
    (folder / "good.jpg").write_bytes(photo("lund", "02.jpg").read_bytes())
    done = geolocate(url, data, "query", "--batch", str(folder), "-c", "lund")
    assert done.returncode == 3
    bad = str(folder / "bad.jpg")
    assert bad not in done.stdout and "good.jpg" in done.stdout
    errors = [line for line in done.stderr.splitlines() if bad in line]
    assert len(errors) == 1 and errors[0].count(bad) == 1 and "not an image" in errors[0]


# -- priors


def test_a_prior_covering_no_cell_says_how_far_the_nearest_is(lund: Lund) -> None:
    _, url, data = lund
    far = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund",
              "--prior", "55.7082,13.1952,300")  # fmt: skip  # 1.1 km north of the street
    assert far.exit_code == 0, far.output
    assert "unknown: no cell to search" in far.stdout
    assert "below the confidence threshold" not in far.stdout
    note = next(line for line in far.stdout.splitlines() if "covers no cell" in line)
    assert "of collection 'lund' (nearest cell" in note
    metres = float(note.split("(nearest cell ")[1].split(" m away")[0].replace(",", ""))
    assert 500 < metres < 1000  # 1.1 km, less the prior's 300 m and a cell's radius


@pytest.mark.slow
def test_swapped_lat_lon_is_warned(lund: Lund) -> None:
    _, url, data = lund
    swapped = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund",
                  "--prior", "13.1952,55.6982,300", "--json")  # fmt: skip
    assert swapped.exit_code == 0, swapped.output
    notes = json.loads(swapped.stdout)["notes"]
    assert any("with the two swapped" in n and "did you mean 55.6982,13.1952,300" in n
               for n in notes)  # fmt: skip
    right = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund",
                "--prior", "55.6982,13.1952,300", "--json")  # fmt: skip
    assert not any("swapped" in n for n in json.loads(right.stdout)["notes"])


def test_help_and_bbox_error_say_which_order(lund: Lund) -> None:
    _, url, data = lund
    helped = " ".join(cli(url, data, "query", "--help").output.split())  # unwrapped
    assert "LAT,LON,RADIUS_M: latitude first" in helped
    assert "WEST,SOUTH,EAST,NORTH in degrees: longitude first" in helped
    swapped = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund",
                  "--prior-bbox", "55.69,13.18,55.71,13.21", "--json")  # fmt: skip
    assert swapped.exit_code == 0, swapped.output
    assert any("did you mean 13.18,55.69,13.21,55.71" in n
               for n in json.loads(swapped.stdout)["notes"])  # fmt: skip
    bad = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund",
              "--prior-bbox", "13.21,55.69,13.18,55.71")  # fmt: skip  # west > east
    said = " ".join(bad.output.split())
    assert bad.exit_code == 2 and len(bad.output.strip().splitlines()) == 1, bad.output
    assert "longitude first" in said and "LAT,LON,RADIUS_M, latitude first" in said


# -- pictures


@pytest.mark.slow
def test_save_matches_labels_and_says_where(lund: Lund, tmp_path: Path) -> None:
    _, url, data = lund
    png = tmp_path / "best.png"
    done = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund", "-o", str(png))
    assert done.exit_code == 0, done.output
    assert f"wrote the best match's inliers to {png}" in done.stdout
    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > image.shape[0]
    # The title band above the pictures is white with dark text; labels sit on dark boxes.
    band = image[:40]
    assert (band > 240).mean() > 0.8 and (band < 80).mean() > 0.005
    args = ["query", str(photo("lund", "02.jpg")), "-c", "lund", "-o", str(png), "--json"]
    answer = json.loads(cli(url, data, *args).stdout)
    assert answer["matches_png"] == str(png)


# -- old spellings keep working, with a warning


@pytest.mark.slow
def test_old_spellings_work_with_a_deprecation_warning(lund: Lund, tmp_path: Path) -> None:
    _, url, data = lund
    queries = queries_csv(tmp_path, 2)
    old = ["-q", str(queries), "--k", "1,2", "--out", str(tmp_path / "old"),
           "--plot", str(tmp_path / "plots")]  # fmt: skip
    done = cli(url, data, "evaluate", "-c", "lund", *old, "--json")
    assert done.exit_code == 0, done.output
    for old, new in (("-q VALUE", "--queries"), ("--k", "--top-k"), ("--out", "--output"),
                     ("--plot DIR", "--plots")):  # fmt: skip
        assert f"warning: {old} is deprecated" in done.stderr and f"use {new}" in done.stderr
    summary = json.loads(done.stdout)
    assert summary["ks"] == [1, 2] and summary["out_dir"] == str(tmp_path / "old")
    assert (tmp_path / "plots" / "recall_at_k.png").is_file()
    run = str(summary["run"])
    report = cli(url, data, "report", run, "--out", str(tmp_path / "r"))
    assert report.exit_code == 0 and (tmp_path / "r" / "index.html").is_file()
    assert "warning: --out is deprecated" in report.stderr
    top = cli(url, data, "query", str(photo("lund", "02.jpg")), "-c", "lund", "--top", "2",
              "--json")  # fmt: skip
    assert len(json.loads(top.stdout)["results"]) == 2 and "--top is deprecated" in top.stderr


@pytest.mark.slow
def test_compare_names_the_query_set_and_the_query_count_apart(lund: Lund, tmp_path: Path) -> None:
    _, url, data = lund
    queries = queries_csv(tmp_path, 2)
    ids = []
    for prior in ("none", "truth:50"):
        done = cli(url, data, "evaluate", "-c", "lund", "--queries", str(queries),
                   "--prior", prior, "--json")  # fmt: skip
        assert done.exit_code == 0, done.output
        ids.append(str(json.loads(done.stdout)["run"]))
    compared = cli(url, data, "evaluate", "--compare", *ids)
    assert compared.exit_code == 0, compared.output
    names = [cells[1].strip() for line in compared.stdout.splitlines()
             if len(cells := line.split("│")) > 2]  # fmt: skip
    assert names.count("queries") == 1 and names.count("query set") == 1, compared.stdout
