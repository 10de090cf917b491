"""A plan as files: points.csv (one row per view) and points.geojson (one feature per point).

Both are written to a temporary name and renamed, and both list points in the same order
(roads first, then the grid, north to south), so a re-run with the same inputs writes
byte-identical files.
"""

import csv
import json
import os
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, text

from geolocate.plan.store import Plan

CSV_HEADER = ("lat", "lon", "heading_deg", "fov_deg", "width", "height", "source")

ROWS = """
SELECT source, ordinal, round(ST_Y(geom_wgs84)::numeric, 7), round(ST_X(geom_wgs84)::numeric, 7)
FROM plan_points WHERE plan_id = :p
ORDER BY CASE source WHEN 'road' THEN 0 ELSE 1 END, ordinal
"""


def _replace(path: Path, write: Any) -> None:
    part = path.with_name(path.name + ".part")
    with part.open("w", newline="", encoding="utf-8") as f:
        write(f)
    os.replace(part, path)


def write_plan(conn: Connection, plan: Plan, out_dir: Path) -> dict[str, str]:
    """Write the plan's files into `out_dir`; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    points = conn.execute(text(ROWS), {"p": plan.id}).all()
    headings = int(plan.params["headings"])
    fov = f"{float(plan.params['fov_deg']):g}"
    width, height = int(plan.params["width"]), int(plan.params["height"])
    steps = [f"{k * 360 / headings:g}" for k in range(headings)]

    def rows(f: Any) -> None:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(CSV_HEADER)
        for source, _ordinal, lat, lon in points:
            for heading in steps:
                w.writerow((lat, lon, heading, fov, width, height, source))

    def features(f: Any) -> None:
        collection = {
            "type": "FeatureCollection",
            "name": plan.name,
            "features": [
                {
                    "type": "Feature",
                    "id": n,
                    "properties": {"source": source, "ordinal": ordinal, "headings": headings},
                    "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]},
                }
                for n, (source, ordinal, lat, lon) in enumerate(points, 1)
            ],
        }
        json.dump(collection, f, separators=(",", ":"))
        f.write("\n")

    csv_path, geojson_path = out_dir / "points.csv", out_dir / "points.geojson"
    _replace(csv_path, rows)
    _replace(geojson_path, features)
    return {"csv": str(csv_path), "geojson": str(geojson_path)}
