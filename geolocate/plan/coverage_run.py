"""`geolocate coverage` as a function: numbers, and the files a person looks at."""

import csv
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.errors import ConfigError, InvalidOption
from geolocate.evaluate.truth import load_queries
from geolocate.plan import store
from geolocate.plan.coverage import Area, nearest, nearest_by_source, sample_images, uncovered
from geolocate.plan.coverage_plots import coverage_map, histogram
from geolocate.plan.inputs import read_region

MAP_POINTS = 20_000


def measure(
    engine: Engine,
    collection: str | None,
    *,
    region: Path | None = None,
    plan: str | None = None,
    queries: Path | None = None,
    within_m: float = 50.0,
    resolution_m: float | None = None,
    top: int = 20,
    out_dir: Path | None = None,
) -> dict[str, Any]:
    """Query distances to the nearest photo, and the uncovered part of a region or plan."""
    t0 = time.perf_counter()
    if not within_m > 0:
        raise InvalidOption("within_m", within_m, "must be more than 0 metres")
    resolution = within_m / 5 if resolution_m is None else resolution_m
    if not resolution > 0:
        raise InvalidOption("resolution_m", resolution_m, "must be more than 0 metres")
    if region is not None and plan is not None:
        raise ConfigError("give --region or --plan, not both")
    if region is None and plan is None and queries is None:
        raise ConfigError("nothing to measure: give --queries, --region or --plan")
    cases = []
    if queries is not None:
        found, bad = load_queries(queries)
        if bad:
            raise ConfigError(f"{queries}: {len(bad)} unusable row(s), the first: {bad[0]}")
        if not found:
            raise ConfigError(f"{queries} holds no query positions")
        cases = [(c.lat, c.lon) for c in found]
    area_geojson = None if region is None else read_region(region)
    report: dict[str, Any] = {"within_m": within_m}
    with engine.begin() as conn:
        name = collection or collections.default_name(conn)
        coll = collections.require(conn, name)
        report |= {"collection": coll.name, "srid": coll.srid}
        per_query = nearest(conn, coll.id, coll.srid, cases) if cases else []
        chosen = None if plan is None else store.require(conn, plan)
        if per_query and chosen is not None:
            by_source = nearest_by_source(conn, coll.id, chosen.id)
            for n, q in enumerate(per_query):
                q["distance_road_m"] = by_source["road"][n]
                q["distance_grid_m"] = by_source["grid"][n]
        area = None
        if area_geojson is not None:
            store.stage(conn, "cov_region", [area_geojson])
            area = uncovered(conn, coll.id, coll.srid, Area(region=True), within_m, resolution, top)
        elif chosen is not None:
            area = uncovered(
                conn, coll.id, coll.srid, Area(plan_id=chosen.id), within_m, resolution, top
            )
        images = sample_images(conn, coll.id, within_m, MAP_POINTS) if area and out_dir else []
        if area and out_dir and per_query:
            from pyproj import Transformer

            to_local = Transformer.from_crs(4326, coll.srid, always_xy=True)
            for q in per_query:
                q["local"] = to_local.transform(q["lon"], q["lat"])
    if per_query:
        distances = [q["distance_m"] for q in per_query if q["distance_m"] is not None]
        inside = sum(d <= within_m for d in distances)
        report["queries"] = {
            "n": len(per_query),
            "n_within": inside,
            "share_within": inside / len(per_query),
            "median_distance_m": statistics.median(distances) if distances else None,
            "per_query": [{k: v for k, v in q.items() if k != "local"} for q in per_query],
        }
        if "distance_road_m" in per_query[0]:  # Fig. 2 (a) road, (b) grid, (c) both
            report["queries"]["by_source"] = _by_source(per_query, within_m)
    if area is not None:
        report["area"] = {
            "source": "region" if region is not None else "plan",
            "resolution_m": resolution,
            **{k: v for k, v in area.items() if k not in ("polygons", "outline_local")},
            "capture_next": [
                {k: v for k, v in n.items() if k != "local"} for n in area["capture_next"]
            ],
            "n_uncovered_polygons": len(area["polygons"]),
            "uncovered_m2": sum(p["area_m2"] for p in area["polygons"]),
        }
    if out_dir is not None:
        report["files"] = _write(out_dir, report, per_query, area, images, coll.srid, within_m)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return report


def _by_source(per_query: list[dict[str, Any]], within_m: float) -> dict[str, Any]:
    """The share within `within_m` of a photo from the plan's roads, grid, or either."""
    found = {}
    for name, keys in (
        ("road", ("distance_road_m",)),
        ("grid", ("distance_grid_m",)),
        ("both", ("distance_road_m", "distance_grid_m")),
    ):
        near = [min((q[k] for k in keys if q[k] is not None), default=None) for q in per_query]
        inside = sum(d is not None and d <= within_m for d in near)
        found[name] = {"n_within": inside, "share_within": inside / len(per_query)}
    return found


def _write(
    out_dir: Path,
    report: dict[str, Any],
    per_query: list[dict[str, Any]],
    area: dict[str, Any] | None,
    images: list[tuple[float, float]],
    srid: int,
    within_m: float,
) -> dict[str, str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    if per_query:
        path = out_dir / "distances.csv"
        with path.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(("lat", "lon", "nearest_image_id", "distance_m", "within"))
            for q in per_query:
                d = q["distance_m"]
                w.writerow(
                    (
                        q["lat"],
                        q["lon"],
                        q["nearest_image_id"],
                        "" if d is None else f"{d:.2f}",
                        d is not None and d <= within_m,
                    )
                )
        files["distances_csv"] = str(path)
        panels = {"all photos": [q["distance_m"] for q in per_query]}
        if "distance_road_m" in per_query[0]:
            panels = {
                "(a) road photos": [q["distance_road_m"] for q in per_query],
                "(b) grid photos": [q["distance_grid_m"] for q in per_query],
                "(c) road + grid": [
                    min(
                        (d for d in (q["distance_road_m"], q["distance_grid_m"]) if d is not None),
                        default=None,
                    )
                    for q in per_query
                ],
            }
        histogram(panels, within_m, out_dir / "distances.png")
        files["histogram_png"] = str(out_dir / "distances.png")
    if area is not None:
        features = [
            {
                "type": "Feature",
                "id": p["rank"],
                "properties": {"rank": p["rank"], "area_m2": round(p["area_m2"], 1)},
                "geometry": json.loads(p["geojson"]),
            }
            for p in area["polygons"]
        ]
        path = out_dir / "uncovered.geojson"
        part = path.with_name(path.name + ".part")
        part.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")
        os.replace(part, path)
        files["uncovered_geojson"] = str(path)
        path = out_dir / "capture-next.csv"
        with path.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(("rank", "lat", "lon", "gain_m2", "source", "ordinal"))
            for rank, n in enumerate(area["capture_next"], 1):
                w.writerow(
                    (
                        rank,
                        f"{n['lat']:.7f}",
                        f"{n['lon']:.7f}",
                        f"{n['gain_m2']:.0f}",
                        n["source"],
                        n["ordinal"],
                    )
                )
        files["capture_next_csv"] = str(path)
        marks = [
            (*q["local"], q["distance_m"] is not None and q["distance_m"] <= within_m)
            for q in per_query
            if "local" in q
        ]
        coverage_map(area, images, marks, within_m, srid, out_dir / "coverage.png")
        files["map_png"] = str(out_dir / "coverage.png")
    return files
