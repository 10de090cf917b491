"""Database image positions without pixels, streamed: `geolocate synth positions`.

Rows are the ones `synth city` would render for the same seed, origin and extent: sample
point p, heading k gives `db/p{p:07d}_h{k:02d}.jpg` at the street bearing + 30 k degrees.
The layout holds one float triple per sample point (12 rows each); rows are built and
written one chunk at a time with numpy, so 10 million rows never exist at once.
"""

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from geolocate.errors import ConfigError
from geolocate.progress import Event, Progress, silent
from geolocate.synth.geo import check_extent, check_origin, to_latlon
from geolocate.synth.layout import (
    HEADINGS,
    URBAN_SHARE,
    Layout,
    make_layout,
    points_needed,
    urban_share_for,
)

CHUNK_POINTS = 50_000
HEADER = "path,lat,lon,heading\n"


@dataclass(frozen=True)
class DbRows:
    """A slice of the database rows, as arrays."""

    point: NDArray[np.int64]
    k: NDArray[np.int64]
    lat: NDArray[np.float64]
    lon: NDArray[np.float64]
    centideg: NDArray[np.int64]  # heading in 0.01 degrees, exactly as CSV and EXIF carry it

    @property
    def heading(self) -> NDArray[np.float64]:
        return self.centideg / 100.0

    def paths(self) -> list[str]:
        return [db_path(int(p), int(k)) for p, k in zip(self.point, self.k, strict=True)]


def db_path(point: int, k: int) -> str:
    return f"db/p{point:07d}_h{k:02d}.jpg"


def db_rows(
    layout: Layout, origin: tuple[float, float], total: int, start: int, stop: int
) -> DbRows:
    """Rows [start, stop) of the first `total` database images, points in layout order."""
    rows = np.arange(start, min(stop, total), dtype=np.int64)
    point, k = np.divmod(rows, HEADINGS)
    lat, lon = to_latlon(origin[0], origin[1], layout.x[point], layout.y[point])
    # Integer centi-degrees: the 12 headings of a point differ by exactly 30 degrees.
    centideg = (np.round(layout.bearing[point] * 100).astype(np.int64) + 3000 * k) % 36000
    return DbRows(point, k, lat, lon, centideg)


def validate(count: int, origin: tuple[float, float], extent_km: float | None) -> None:
    if count < 1:
        raise ConfigError(f"the count must be a positive number of images, got {count}")
    check_origin(*origin)
    if extent_km is not None:
        check_extent(extent_km, origin[0])


@functools.cache
def _heading_text() -> list[str]:
    return [f"{c // 100}.{c % 100:02d}" for c in range(36000)]


def _chunks(layout: Layout, origin: tuple[float, float], count: int) -> Iterator[tuple[int, str]]:
    step = CHUNK_POINTS * HEADINGS
    headings = _heading_text()
    for start in range(0, count, step):
        r = db_rows(layout, origin, count, start, start + step)
        # lat,lon are formatted once per sample point and shared by its 12 rows.
        first = np.flatnonzero(np.r_[True, r.point[1:] != r.point[:-1]])
        where = [
            f",{a:.7f},{o:.7f},"
            for a, o in zip(r.lat[first].tolist(), r.lon[first].tolist(), strict=True)
        ]
        slot = np.cumsum(np.r_[False, r.point[1:] != r.point[:-1]]).tolist()
        text = "".join(
            f"db/p{p:07d}_h{k:02d}.jpg{where[s]}{headings[c]}\n"
            for p, k, s, c in zip(
                r.point.tolist(), r.k.tolist(), slot, r.centideg.tolist(), strict=True
            )
        )
        yield len(r.point), text


def write_positions(
    out: Path,
    count: int,
    seed: int = 0,
    origin: tuple[float, float] = (55.7047, 13.1910),
    extent_km: float | None = None,
    progress: Progress = silent,
    density_contrast: float | None = None,
) -> Layout:
    """Write `count` rows `path,lat,lon,heading`; returns the layout they lie on."""
    validate(count, origin, extent_km)
    extent = None if extent_km is None else extent_km * 1000
    share = (
        URBAN_SHARE
        if density_contrast is None
        else urban_share_for(density_contrast, points_needed(count), extent)
    )
    layout = make_layout(seed, points_needed(count), extent, share)
    tmp = out.with_name(out.name + ".part")
    with tmp.open("w", encoding="ascii", newline="") as fh:
        fh.write(HEADER)
        progress(Event("positions", total=count))
        for n, text in _chunks(layout, origin, count):
            fh.write(text)
            progress(Event("positions", advance=n))
    tmp.replace(out)
    return layout


def density_per_km2(layout: Layout) -> tuple[float, float]:
    """Images per km² inside the urban cores and in the countryside around them."""
    core_area = sum(math.pi * c.radius**2 for c in layout.cores)
    rural_area = max(layout.extent_m**2 - core_area, 1.0)
    urban = HEADINGS * float(layout.urban.sum())
    rural = HEADINGS * float((~layout.urban).sum())
    return urban / core_area * 1e6, rural / rural_area * 1e6
