"""The synthetic city's road network as GeoJSON: `roads.geojson` for `geolocate plan roads`.

The same streets the sample points were placed on: each core's street grid (both
directions, out to where its samples can reach) and the rural roads between and beyond
the cores, in WGS84 through the city's own projection (equirectangular about the origin).
"""

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from geolocate.synth.geo import to_latlon
from geolocate.synth.layout import STREET_SPACING_M, Core, Layout


def _core_streets(core: Core) -> list[np.ndarray]:
    s = STREET_SPACING_M
    reach = core.radius * 1.3 + s
    k = math.ceil(reach / s)
    c, sn = math.cos(core.rotation), math.sin(core.rotation)
    streets = []
    for offset in np.arange(-k, k + 1) * s:
        for lu, lv in (((-reach, reach), (offset, offset)), ((offset, offset), (-reach, reach))):
            u, v = np.array(lu), np.array(lv)
            streets.append(np.column_stack([core.x + u * c - v * sn, core.y + u * sn + v * c]))
    return streets


def roads_geojson(layout: Layout, origin: tuple[float, float]) -> dict[str, Any]:
    lines = [(line, "street") for core in layout.cores for line in _core_streets(core)]
    lines += [(line, "rural") for line in layout.roads if len(line) >= 2]
    half = layout.extent_m / 2
    features = []
    for n, (xy, kind) in enumerate(lines):
        xy = np.clip(xy, -half, half)  # the region's edge, as the samples are
        lat, lon = to_latlon(origin[0], origin[1], xy[:, 0], xy[:, 1])
        coords = [[round(float(a), 7), round(float(b), 7)] for a, b in zip(lon, lat, strict=True)]
        features.append(
            {
                "type": "Feature",
                "id": n,
                "properties": {"highway": "residential" if kind == "street" else "unclassified"},
                "geometry": {"type": "LineString", "coordinates": coords},
            }
        )
    return {"type": "FeatureCollection", "features": features}


def write_roads(path: Path, layout: Layout, origin: tuple[float, float]) -> None:
    path.write_text(json.dumps(roads_geojson(layout, origin), separators=(",", ":")) + "\n")
