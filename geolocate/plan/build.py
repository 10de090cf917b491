"""`geolocate plan roads` and `plan grid` as functions: inputs in, a stored plan and files out."""

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Engine

from geolocate.errors import InvalidOption
from geolocate.plan import store
from geolocate.plan.export import write_plan
from geolocate.plan.grid import grid_points
from geolocate.plan.inputs import read_region, read_roads
from geolocate.plan.roads import road_points

DEFAULT_VIEWS = {"headings": 12, "fov_deg": 67.0, "width": 640, "height": 640}


@dataclass(frozen=True)
class Views:
    """The photos taken at each point; None keeps the plan's (or the paper's) value."""

    headings: int | None = None
    fov_deg: float | None = None
    width: int | None = None
    height: int | None = None

    def merged(self, params: dict[str, Any]) -> dict[str, Any]:
        given = {k: v for k, v in vars(self).items() if v is not None}
        return {k: given.get(k, params.get(k, v)) for k, v in DEFAULT_VIEWS.items()}


def _check(spacing_m: float, max_points: int, views: Views) -> None:
    if not spacing_m > 0:
        raise InvalidOption("spacing_m", spacing_m, "must be more than 0 metres")
    if max_points < 1:
        raise InvalidOption("max_points", max_points, "must be at least 1")
    if views.headings is not None and views.headings < 1:
        raise InvalidOption("headings", views.headings, "must be at least 1")
    if views.fov_deg is not None and not 0 < views.fov_deg <= 360:
        raise InvalidOption("fov_deg", views.fov_deg, "must be in (0, 360] degrees")


def _report(
    plan: store.Plan, counts: dict[str, int], files: dict[str, str], t0: float
) -> dict[str, Any]:
    n = counts["road"] + counts["grid"]
    return {
        "plan": plan.name,
        "srid": plan.srid,
        "n_road_points": counts["road"],
        "n_grid_points": counts["grid"],
        "n_points": n,
        "n_views": n * int(plan.params["headings"]),
        **plan.params,
        **files,
        "seconds": round(time.perf_counter() - t0, 3),
    }


def plan_roads(
    engine: Engine,
    roads: Path,
    out_dir: Path,
    *,
    name: str | None = None,
    spacing_m: float = 80.0,
    views: Views = Views(),
    highway: frozenset[str] | None = None,
    max_points: int = 1_000_000,
) -> dict[str, Any]:
    """Points every `spacing_m` along the roads; replaces the plan's points (its grid too)."""
    t0 = time.perf_counter()
    _check(spacing_m, max_points, views)
    lines = read_roads(roads, highway)
    with engine.begin() as conn:
        store.stage(conn, "plan_roads", lines)
        plan = store.find_or_create(conn, name or _stem(roads), "plan_roads")
        params = views.merged(plan.params)
        params["road"] = {"spacing_m": spacing_m, "input": str(roads)}
        if highway is not None:
            params["road"]["highway"] = sorted(highway)
        plan = store.save_params(conn, plan, params)
        road_points(conn, plan, spacing_m, max_points)
        files = write_plan(conn, plan, out_dir)
        return _report(plan, store.counts(conn, plan), files, t0)


def plan_grid(
    engine: Engine,
    region: Path,
    out_dir: Path,
    *,
    name: str | None = None,
    spacing_m: float = 80.0,
    away_m: float = 40.0,
    views: Views = Views(),
    max_points: int = 1_000_000,
) -> dict[str, Any]:
    """A grid over the region, away from the plan's road points; replaces its grid."""
    t0 = time.perf_counter()
    _check(spacing_m, max_points, views)
    if away_m < 0:
        raise InvalidOption("away_m", away_m, "must be 0 or more metres")
    area = read_region(region)
    with engine.begin() as conn:
        store.stage(conn, "plan_region", [area])
        plan = store.find_or_create(conn, name or _stem(region), "plan_region")
        params = views.merged(plan.params)
        params["grid"] = {"spacing_m": spacing_m, "away_from_roads_m": away_m, "input": str(region)}
        plan = store.save_params(conn, plan, {**plan.params, **params})
        grid_points(conn, plan, spacing_m, away_m, max_points)
        files = write_plan(conn, plan, out_dir)
        return _report(plan, store.counts(conn, plan), files, t0)


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".osm.pbf", ".geojson", ".json", ".pbf", ".osm"):
        if name.endswith(suffix):
            return name[: -len(suffix)] or name
    return path.stem
