"""Names and manifests that are not UTF-8, and failure records that follow the path."""

import os
from pathlib import Path

import pytest
from flow import cli
from photos import copy_photos, photo
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.ingest.pipeline import EXIT_SOME_FAILED, IngestOptions, ingest
from geolocate.workspace import Workspace

FAST = {"workers": 2, "max_side": 512, "max_features": 300}
LATIN1 = os.fsdecode(b"p0000001_zz\xe9.jpg")  # a Latin-1 byte: the OS gives a surrogate


def failures(engine: Engine) -> dict[str, str]:
    with engine.connect() as conn:
        found = conn.execute(text("SELECT path, detail FROM ingest_failures"))
        return {r.path: r.detail for r in found}


def stored(engine: Engine) -> set[str]:
    with engine.connect() as conn:
        return set(conn.execute(text("SELECT source_path FROM images")).scalars())


def test_a_latin1_file_name_is_one_failure_and_the_rest_land(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    folder = tmp_path / "in"
    copy_photos("lund", folder, ["01.jpg", "03.jpg"])
    (folder / LATIN1).write_bytes(photo("lund", "05.jpg").read_bytes())
    ws = Workspace(engine, tmp_path / "data", "c")
    for run in range(2):  # the re-run completes too: nothing else is left to do
        summary = ingest(ws, [folder], IngestOptions(**FAST))  # type: ignore[arg-type]
        assert (summary.ingested, summary.present) == ((2, 0) if run == 0 else (0, 2))
        assert [(p, e.reason) for p, e in summary.failures] == [
            (f"{folder}/p0000001_zz\\xe9.jpg", "file-name")
        ]
        assert summary.exit_code == EXIT_SOME_FAILED
    assert stored(engine) == {str(folder / "01.jpg"), str(folder / "03.jpg")}
    [(path, detail)] = failures(engine).items()
    assert detail == f"{path}: the file name is not UTF-8 text; rename it (e.g. with " + (
        "convmv -f latin1 -t utf8) and ingest again"
    )
    # No orphan shard: the one shard written is the one the rows point to.
    assert len(list((tmp_path / "data").glob("features/**/*.npy"))) == 1

    report = cli(db_url, tmp_path / "data", "ingest", "--report", "-c", "c")
    assert report.exit_code == 0 and "p0000001_zz\\xe9.jpg" in report.output


@pytest.mark.parametrize("positions_only", [False, True])
def test_a_manifest_with_a_latin1_byte_is_one_line_naming_it(
    db_url: URL, tmp_path: Path, positions_only: bool
) -> None:
    copy_photos("lund", tmp_path, ["01.jpg"])
    manifest = tmp_path / "manifest.csv"
    manifest.write_bytes(b"path,lat,lon\n01.jpg,55.69816,13.19538\nzz\xe9.jpg,55.69827,13.1951\n")
    extra = ["--positions-only"] if positions_only else []
    result = cli(db_url, tmp_path / "data", "ingest", str(manifest), "-c", "m", *extra)
    assert result.exit_code == 2
    assert result.output == f"error: {manifest}:3: not UTF-8 text (save the manifest as UTF-8)\n"


@pytest.mark.parametrize("positions_only", [False, True])
def test_a_row_that_later_succeeds_leaves_no_failure(
    engine: Engine, tmp_path: Path, positions_only: bool
) -> None:
    copy_photos("lund", tmp_path / "set", ["01.jpg", "03.jpg"])
    manifest = tmp_path / "set" / "manifest.csv"
    rows = "01.jpg,55.69816,13.19538\n03.jpg,{lat},13.19513\n,55.7,13.2\n"
    manifest.write_text("path,lat,lon\n" + rows.format(lat="north"))
    ws = Workspace(engine, tmp_path / "data", "c")
    opts = IngestOptions(positions_only=positions_only, **FAST)  # type: ignore[arg-type]
    first = ingest(ws, [manifest], opts)
    assert sorted(str(e) for _, e in first.failures) == [
        f"{manifest}:3: lat 'north' is not a number",
        f"{manifest}:4: the path is empty",
    ]
    # One path form: the row's failure is stored under the absolute path images use.
    assert set(failures(engine)) == {str(tmp_path / "set" / "03.jpg"), f"{manifest}:4"}

    manifest.write_text("path,lat,lon\n" + rows.format(lat="55.69826"))
    again = ingest(ws, [manifest], opts)
    assert (again.ingested, again.present) == (1, 1)
    assert stored(engine) == {str(tmp_path / "set" / n) for n in ("01.jpg", "03.jpg")}
    assert set(failures(engine)) == {f"{manifest}:4"}  # 03.jpg's failure went with success


def test_a_fifo_named_jpg_is_one_failure_and_the_ingest_finishes(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """Only regular files are opened: a FIFO would block the hash's open for ever."""
    folder = tmp_path / "in"
    copy_photos("lund", folder, ["01.jpg"])
    os.mkfifo(folder / "02.jpg")
    result = cli(db_url, tmp_path / "data", "ingest", str(folder), "-c", "f")
    assert result.exit_code == EXIT_SOME_FAILED, result.output
    assert stored(engine) == {str(folder / "01.jpg")}
    assert failures(engine) == {
        str(folder / "02.jpg"): f"{folder / '02.jpg'}: is a named pipe (FIFO), not a photo file"
    }


def test_a_manifest_row_with_an_overlong_path_fails_alone(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """A path component over 255 bytes (ENAMETOOLONG) or a 3,000-character path is that
    row's failure; the other rows land."""
    copy_photos("lund", tmp_path, ["01.jpg"])
    long_name = "x" * 300 + ".jpg"
    deep = "/".join(["d" * 200] * 15) + "/p.jpg"
    manifest = tmp_path / "manifest.csv"
    manifest.write_text(
        "path,lat,lon\n01.jpg,55.69816,13.19538\n"
        f"{long_name},55.69827,13.1951\n{deep},55.69827,13.1951\n"
    )
    result = cli(db_url, tmp_path / "data", "ingest", str(manifest), "-c", "m")
    assert result.exit_code == EXIT_SOME_FAILED, result.output
    assert "Traceback" not in result.output
    assert stored(engine) == {str(tmp_path / "01.jpg")}
    found = failures(engine)
    assert found == {
        str(tmp_path / long_name): f"{tmp_path / long_name}: cannot read (File name too long)",
        str(tmp_path / deep): f"{tmp_path / deep}: file not found",
    }
