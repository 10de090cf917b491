"""Real photos from ../shared/data and bad files made from them, for the ingest tests."""

import csv
import os
import shutil
from pathlib import Path

import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """The shared photo sets (GEOLOCATE_TEST_DATA or ../shared/data); skip when absent."""
    for candidate in (os.environ.get("GEOLOCATE_TEST_DATA"), REPO.parent / "shared" / "data"):
        if candidate and (Path(candidate) / "lund" / "manifest.csv").is_file():
            return Path(candidate)
    pytest.skip("real photo sets not found: set GEOLOCATE_TEST_DATA or put shared/data beside")


def manifest(set_name: str) -> dict[str, dict[str, str]]:
    """file name -> manifest row of a shared set."""
    with open(shared_data() / set_name / "manifest.csv", newline="") as handle:
        return {Path(row["path"]).name: row for row in csv.DictReader(handle)}


def photo(set_name: str, name: str) -> Path:
    return shared_data() / set_name / "images" / name


def copy_photos(set_name: str, dest: Path, names: list[str] | None = None) -> list[Path]:
    dest.mkdir(parents=True, exist_ok=True)
    names = names or sorted(manifest(set_name))
    out = []
    for name in names:
        target = dest / name
        shutil.copyfile(photo(set_name, name), target)
        out.append(target)
    return out


def truncated(src: Path, dest: Path) -> Path:
    data = src.read_bytes()
    dest.write_bytes(data[: len(data) // 2])
    return dest


def with_gps(src: Path, dest: Path, lat: float | None, lon: float | None) -> Path:
    """A copy of ``src`` whose EXIF holds only the given GPS position (None: no GPS at all)."""
    exif = Image.Exif()
    if lat is not None and lon is not None:
        exif[0x8825] = {
            1: "N" if lat >= 0 else "S",
            2: (abs(lat), 0.0, 0.0),
            3: "E" if lon >= 0 else "W",
            4: (abs(lon), 0.0, 0.0),
        }
    with Image.open(src) as img:
        img.save(dest, exif=exif, quality=95)
    return dest


def bomb(dest: Path, side: int = 12_000) -> Path:
    """A tiny PNG that decodes to side x side pixels."""
    Image.new("1", (side, side)).save(dest)
    return dest
