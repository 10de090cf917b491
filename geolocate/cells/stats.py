"""Inspecting a cell set: counts, radii, sizes, and the overlap ratio rho.

rho = (sum of the cells' areas) / (area of their union), as in the paper's Appendix A. The
union's area is computed exactly for circles, not from polygons: by Green's theorem it is
half the integral of x dy - y dx along the union's boundary, which consists of the arcs
of each circle not covered by any other; each arc integrates in closed form. Cost is
O(n·k log k) for n cells with k neighbours each.
"""

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.sql import DB, driver

TWO_PI = 2.0 * math.pi


def union_area(circles: list[tuple[float, float, float]]) -> float:
    """Exact area of the union of circles (x, y, r)."""
    if not circles:
        return 0.0
    from scipy.spatial import cKDTree

    arr = np.asarray(circles, dtype=np.float64)
    xs, ys, rs = arr[:, 0], arr[:, 1], arr[:, 2]
    tree = cKDTree(arr[:, :2])
    reach = 2.0 * float(rs.max())
    total = 0.0
    for i in range(len(arr)):
        x, y, r = float(xs[i]), float(ys[i]), float(rs[i])
        arcs: list[tuple[float, float]] = []
        hidden = False
        for j in tree.query_ball_point((x, y), r + reach):
            if j == i:
                continue
            dx, dy, rj = float(xs[j]) - x, float(ys[j]) - y, float(rs[j])
            d = math.hypot(dx, dy)
            if d >= r + rj:
                continue  # apart (or touching)
            if d == 0.0 and rj == r:
                if j < i:  # an identical circle counts once
                    hidden = True
                    break
                continue
            if d <= rj - r:
                hidden = True  # inside j
                break
            if d <= r - rj:
                continue  # j lies inside i: no effect on i's boundary
            a = math.atan2(dy, dx)
            h = math.acos(max(-1.0, min(1.0, (r * r + d * d - rj * rj) / (2.0 * r * d))))
            arcs.append(((a - h) % TWO_PI, 2.0 * h))
        if hidden:
            continue
        for t0, t1 in _uncovered(arcs):
            total += 0.5 * (
                r * r * (t1 - t0)
                + x * r * (math.sin(t1) - math.sin(t0))
                - y * r * (math.cos(t1) - math.cos(t0))
            )
    return total


def _uncovered(covered: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The parts of [0, 2π) outside the covered arcs (start, length)."""
    if not covered:
        return [(0.0, TWO_PI)]
    spans: list[tuple[float, float]] = []
    for start, length in covered:
        end = start + length
        if end > TWO_PI:
            spans.append((start, TWO_PI))
            spans.append((0.0, end - TWO_PI))
        else:
            spans.append((start, end))
    spans.sort()
    free: list[tuple[float, float]] = []
    at = 0.0
    for s, e in spans:
        if s > at:
            free.append((at, s))
        at = max(at, e)
    if at < TWO_PI:
        free.append((at, TWO_PI))
    return free


@dataclass(frozen=True)
class CellRow:
    id: int
    x: float
    y: float
    radius_m: float
    depth: int
    orientation: int
    n_images: int
    n_features: int
    over_limit: bool


def resolve(conn: DB, collection: str | None) -> Collection:
    """The named collection, or the catalogue's only one (the rule of every command)."""
    return collections.require(conn, collection or collections.default_name(conn))


def cells_of(conn: DB, set_id: int) -> list[CellRow]:
    rows = driver(conn).execute(
        "SELECT cl.id, ST_X(cl.centre), ST_Y(cl.centre), cl.radius_m, cl.depth, cl.orientation, "
        "cl.n_images, cl.n_features, cl.over_limit FROM cell_set_cells sc "
        "JOIN cells cl ON cl.id = sc.cell_id WHERE sc.set_id = %s ORDER BY cl.id",
        (set_id,),
    )
    return [
        CellRow(
            int(r[0]),
            float(r[1]),
            float(r[2]),
            float(r[3]),
            int(r[4]),
            int(r[5]),
            int(r[6]),
            int(r[7]),
            bool(r[8]),
        )
        for r in rows
    ]


def summarize(cells: list[CellRow]) -> dict[str, Any]:
    """Count, radii, size distribution and rho of a list of cells."""
    if not cells:
        return {"n_cells": 0}
    radii = np.array([c.radius_m for c in cells])
    sizes = np.array([c.n_images for c in cells])
    circles = [(c.x, c.y, c.radius_m) for c in cells]
    area_sum = float(np.sum(np.pi * radii**2))
    area_union = union_area(circles)
    return {
        "n_cells": len(cells),
        "radius_m": {
            "min": float(radii.min()),
            "median": float(np.median(radii)),
            "max": float(radii.max()),
        },
        "n_images": {
            "min": int(sizes.min()),
            "p10": float(np.percentile(sizes, 10)),
            "median": float(np.median(sizes)),
            "p90": float(np.percentile(sizes, 90)),
            "max": int(sizes.max()),
            "total_memberships": int(sizes.sum()),
        },
        "size_histogram": size_histogram(sizes),
        "depths": _depths(cells),
        "over_limit": [c.id for c in cells if c.over_limit],
        "area_sum_km2": area_sum / 1e6,
        "area_union_km2": area_union / 1e6,
        "rho": area_sum / area_union if area_union > 0 else float("nan"),
    }


def size_histogram(sizes: np.ndarray, bins: int = 10) -> dict[str, list[int]]:
    """Counts of cells per size bin; ``edges`` are integers, bins half-open [lo, hi).

    Sizes are whole numbers, so the bins are whole numbers wide: no two bins print alike,
    and a bin one image wide is that one size.
    """
    lo, hi = int(sizes.min()), int(sizes.max())
    width = max(1, math.ceil((hi - lo + 1) / bins))
    edges = list(range(lo, hi + width + 1, width))
    counts, _ = np.histogram(sizes, bins=edges)
    return {"edges": edges, "counts": [int(c) for c in counts]}


def histogram_lines(histogram: dict[str, list[int]], bar: int = 40) -> list[str]:
    """The histogram of :func:`size_histogram` as text: a header, one line per bin."""
    edges, counts = histogram["edges"], histogram["counts"]
    most = max(counts, default=0) or 1
    lines = [f"  {'images per cell':>19}  {'cells':>7}"]
    for lo, hi, n in zip(edges, edges[1:], counts, strict=False):
        span = f"{lo:,}" if hi - lo == 1 else f"{lo:,} .. {hi - 1:,}"
        lines.append(f"  {span:>19}  {n:>7,}  {'#' * round(bar * n / most)}")
    return lines


def _depths(cells: list[CellRow]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in cells:
        out[str(c.depth)] = out.get(str(c.depth), 0) + 1
    return dict(sorted(out.items(), key=lambda kv: int(kv[0])))


def cell_stats(engine: Engine, collection: str | None = None) -> dict[str, Any]:
    """Statistics of the current cell set of ``collection``."""
    with engine.connect() as conn:
        col = resolve(conn, collection)
        current = cellsets.require_current(conn, col)
        cells = cells_of(conn, current.id)
    report = {
        "collection": col.name,
        "srid": col.srid,
        "set_id": current.id,
        "version": current.version,
        "scheme": current.scheme,
        "params": current.params,
        "n_images_covered": current.n_images,
    }
    report.update(summarize(cells))
    return report
