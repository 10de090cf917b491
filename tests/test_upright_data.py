"""Upright learned from the data: index build matches overlapping database photos and
sets ``upright`` from the dominant rotation of their verified matches."""

import csv
import json
from pathlib import Path

from flow import cli, prepared
from photos import manifest, shared_data
from PIL import Image
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.workspace import Workspace


def shown(db_url: URL, data: Path, name: str) -> dict:  # type: ignore[type-arg]
    listed = cli(db_url, data, "collections", "list", "--json")
    assert listed.exit_code == 0, listed.output
    found: dict = next(c for c in json.loads(listed.stdout) if c["name"] == name)  # type: ignore[type-arg]
    return found


def test_lund_stays_upright_and_says_why(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    lund = shown(db_url, tmp_path, "lund")
    seen = lund["upright_evidence"]
    assert lund["upright"] and lund["upright_source"] == "default"
    assert seen["pairs"] >= 4 and seen["rotated"] == 0 and seen["upright"] is True


def turned_lund(folder: Path) -> Path:
    """Lund's database photos, every other one turned 90° (written anew by Pillow: no
    EXIF, so no orientation tag undoes it), positions in a manifest. Turning every photo
    alike would leave the pairs upright to each other: the check compares pairs."""
    folder.mkdir()
    rows = [r for r in manifest("lund").values() if r["role"] == "db"]
    for i, row in enumerate(rows):
        with Image.open(shared_data() / "lund" / row["path"]) as img:
            out = img.transpose(Image.Transpose.ROTATE_90) if i % 2 else img.copy()
        out.save(folder / Path(row["path"]).name, quality=92)
    table = folder / "manifest.csv"
    with table.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["path", "lat", "lon", "role"])
        w.writerows([Path(r["path"]).name, r["lat"], r["lon"], "db"] for r in rows)
    return table


def build(db_url: URL, data: Path, name: str) -> str:
    cells = cli(db_url, data, "cells", "build", "-c", name, "--scheme", "dynamic", "--n-max", "6")
    assert cells.exit_code == 0, cells.output
    indexed = cli(db_url, data, "index", "build", "-c", name)
    assert indexed.exit_code == 0, indexed.output
    return " ".join(indexed.output.split())


def test_turned_photos_become_not_upright_and_a_users_choice_is_kept(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    table = turned_lund(tmp_path / "turned")
    data = tmp_path / "data"
    for name, upright in (("turned", None), ("chosen", True)):
        got = ingest(Workspace(engine, data, name), [table], IngestOptions(upright=upright))
        assert got.failures == []

    said = build(db_url, data, "turned")
    assert "verified photo pairs turn by more than the rotation filter allows: set not " in said
    turned = shown(db_url, data, "turned")
    assert not turned["upright"] and turned["upright_source"] == "data"
    seen = turned["upright_evidence"]
    assert seen["pairs"] >= 4 and seen["rotated_share"] >= 0.25 and seen["upright"] is False

    said = build(db_url, data, "chosen")
    assert "set upright by you" in said and "the data disagrees" in said
    chosen = shown(db_url, data, "chosen")
    assert chosen["upright"] and chosen["upright_source"] == "user"
    assert chosen["upright_evidence"]["disagrees"] is True
    listed = cli(db_url, data, "collections", "list")
    line = next(x for x in listed.output.splitlines() if x.startswith("chosen"))
    assert "(set by the user; the data disagrees:" in line and "verified pairs rotated)" in line
