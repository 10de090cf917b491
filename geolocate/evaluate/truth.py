"""The queries of an evaluation and where each was really taken.

A query set is a CSV (``path,lat,lon`` and optionally ``role`` and ``matches``, as
``geolocate synth city`` and ``../shared/data/*/manifest.csv`` write them) or a folder of
photos with EXIF GPS. A folder holding a ``manifest.csv`` is read through the manifest.
With a ``role`` column only the ``query`` rows count. ``matches`` lists, ``;``-separated and
relative to the manifest, the database photos that truly show what the query shows: with
it precision@k can be measured; without it only distances can.
"""

import csv
import os
from dataclasses import dataclass
from pathlib import Path

from PIL import Image

from geolocate.errors import ConfigError, InvalidOption, RejectedItem
from geolocate.features.image import check_regular
from geolocate.ingest.exif import check_position, gps_position
from geolocate.ingest.sources import IMAGE_SUFFIXES, is_text, manifest_number, not_utf8, shown


@dataclass(frozen=True)
class QueryCase:
    photo: Path
    lat: float
    lon: float
    # Absolute paths of the true database matches; None when the set does not say.
    matches: frozenset[str] | None = None


def load_queries(source: Path) -> tuple[list[QueryCase], list[RejectedItem]]:
    """The queries of ``source`` in a stable order, and the items that cannot be used."""
    if source.is_dir() and (source / "manifest.csv").is_file():
        source = source / "manifest.csv"
    if source.is_file() and source.suffix.lower() == ".csv":
        return _from_csv(source)
    if source.is_dir():
        return _from_folder(source)
    raise InvalidOption(
        "queries", str(source), "is not a folder of geotagged photos or a CSV with path,lat,lon"
    )


def _from_csv(manifest: Path) -> tuple[list[QueryCase], list[RejectedItem]]:
    """Ingest's rules: a manifest that is not UTF-8 is one error naming its line."""
    try:
        return _read_csv(manifest)
    except UnicodeDecodeError:
        raise not_utf8(manifest) from None


def _unnamed(photo: Path) -> RejectedItem | None:
    """A photo whose name is not UTF-8 text cannot be stored with the run: refused alone."""
    if is_text(str(photo)):
        return None
    name = shown(str(photo))
    return RejectedItem(
        "file-name",
        f"{name}: the file name is not UTF-8 text; rename it (e.g. with convmv -f latin1 -t "
        "utf8) and evaluate again",
    )


def _read_csv(manifest: Path) -> tuple[list[QueryCase], list[RejectedItem]]:
    base = manifest.parent.resolve()
    cases: list[QueryCase] = []
    bad: list[RejectedItem] = []
    with open(manifest, newline="", encoding="utf-8-sig") as handle:
        reader = csv.DictReader(handle)
        header = [c.strip() for c in reader.fieldnames or []]
        missing = [c for c in ("path", "lat", "lon") if c not in header]
        if missing:
            raise ConfigError(
                f"{manifest}: header lacks column(s) {', '.join(missing)}: "
                "expected path,lat,lon[,role,matches]"
            )
        reader.fieldnames = header
        for row in reader:
            line = reader.line_num
            if "role" in header and (row.get("role") or "").strip() != "query":
                continue
            name = (row.get("path") or "").strip()
            try:
                lat = manifest_number(row, "lat", line, manifest)
                lon = manifest_number(row, "lon", line, manifest)
                if lat is None or lon is None:
                    raise RejectedItem("manifest", f"{manifest}:{line}: lat and lon are required")
                check_position(lat, lon, f"{manifest}:{line}")
            except RejectedItem as exc:
                bad.append(exc)
                continue
            matches = None
            if "matches" in header:
                listed = (row.get("matches") or "").split(";")
                matches = frozenset(os.path.normpath(base / m.strip()) for m in listed if m.strip())
            if refused := _unnamed(base / name):
                bad.append(refused)
                continue
            cases.append(QueryCase(base / name, lat, lon, matches))
    return cases, bad


def _from_folder(folder: Path) -> tuple[list[QueryCase], list[RejectedItem]]:
    cases: list[QueryCase] = []
    bad: list[RejectedItem] = []
    for photo in sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
        if refused := _unnamed(photo):
            bad.append(refused)
            continue
        try:
            check_regular(photo)  # a FIFO named *.jpg would block the open for ever
            with Image.open(photo) as img:
                position = gps_position(img, photo)
            cases.append(QueryCase(photo.resolve(), position.lat, position.lon))
        except RejectedItem as exc:
            bad.append(exc)
        except OSError as exc:
            bad.append(RejectedItem("unreadable", f"{photo}: cannot read it ({exc})"))
    return cases, bad
