"""The dynamic-radius divisive splitter (Section 4 of the paper), driven from Python.

Python keeps only the frontier of the split tree (a few thousand centres per level) and
the registry of cells generated so far; every membership question is answered in SQL
(:mod:`geolocate.cells.points`). The tree is grown level by level: all cells of one depth
share one radius, so a level is one batch of circle queries. The paper splits "any" cell
over n_max in any order; the cells kept do not depend on that order (a cell's members are
fixed by its circle, and a duplicate is recognised whenever it is generated), so the
breadth-first order is as good as any and lets each level run as one batch.
"""

import math
import time
from dataclasses import dataclass, field
from typing import Any

from geolocate.catalogue.cellsets import CellSet
from geolocate.catalogue.collections import Collection
from geolocate.cells import build, sets
from geolocate.cells.build import BuildReport, LevelReport
from geolocate.cells.geometry import (
    CellRegistry,
    child_centres,
    child_radius,
    covered_radius,
    other_orientation,
)
from geolocate.cells.points import Circle, Scratch, StagedPoints, Workers
from geolocate.errors import EmptyCollection, InvalidOption
from geolocate.progress import Progress, note, silent
from geolocate.workspace import Workspace, writes

COUNTS = ("images", "features")
MAX_DEPTH = 60
ROOT_DIRECTIONS = 256


@dataclass(frozen=True)
class DynamicOptions:
    """A dynamic-radius build (the paper's splitter)."""

    n_max: int = 10_000  # most images (or features) per cell
    count: str = "images"  # what n_max counts: images or features
    min_radius: float = 25.0  # never split below this radius (metres)
    alternate: bool = True  # alternate 0/45 degree split orientations
    connections: int = 2  # database connections counting members in parallel
    purpose: str = "serving"  # 'baseline': a set that never becomes current
    extra_params: dict[str, Any] = field(default_factory=dict)  # recorded with the set

    def validate(self) -> None:
        if self.n_max < 1:
            raise InvalidOption("n_max", self.n_max, "must be at least 1")
        if self.count not in COUNTS:
            raise InvalidOption("count", self.count, f"must be one of {', '.join(COUNTS)}")
        if not self.min_radius > 0 or not math.isfinite(self.min_radius):
            raise InvalidOption(
                "min_radius", self.min_radius, "must be a positive number of metres"
            )
        if self.connections < 1:
            raise InvalidOption("connections", self.connections, "must be at least 1")

    def params(self) -> dict[str, Any]:
        """What the set records of this build (its root is added once known)."""
        return {
            "n_max": self.n_max,
            "count": self.count,
            "min_radius_m": self.min_radius,
            "alternate": self.alternate,
            **self.extra_params,
        }


def root_circle(raw: Any, table: str) -> tuple[float, float, float]:
    """The smallest circle enclosing every staged position (PostGIS ST_MinimumBoundingRadius).

    Running it on millions of points at once costs a ``ST_Collect`` of all of them; the
    circle is fixed by a few hull points, so it is computed on candidates — the positions
    nearest to far-away points in 256 directions — and then verified with one scan: any
    position outside joins the candidates and the circle is recomputed (the smallest
    circle of a subset that encloses all points is the smallest circle of all points).
    """
    x0, x1, y0, y1 = raw.execute(
        f"SELECT min(p[0]), max(p[0]), min(p[1]), max(p[1]) FROM {table}"
    ).fetchone()
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    far = 50.0 * max(x1 - x0, y1 - y0, 1.0)
    cand = raw.execute(
        "SELECT DISTINCT q.x, q.y FROM generate_series(0, %(k)s - 1) a, LATERAL ("
        f"SELECT s.p[0] AS x, s.p[1] AS y FROM {table} s ORDER BY s.p <-> "
        "point(%(mx)s + %(d)s * cos(2 * pi() * a / %(k)s), "
        "%(my)s + %(d)s * sin(2 * pi() * a / %(k)s)) LIMIT 2) q",
        {"k": ROOT_DIRECTIONS, "mx": mx, "my": my, "d": far},
    ).fetchall()
    points = [(float(x), float(y)) for x, y in cand]
    for _ in range(50):
        cx, cy, r = raw.execute(
            "SELECT ST_X(m.center), ST_Y(m.center), m.radius FROM ST_MinimumBoundingRadius("
            "ST_Collect(ARRAY(SELECT ST_MakePoint(x, y) FROM unnest(%s::float8[], "
            "%s::float8[]) AS u(x, y)))) m",
            ([p[0] for p in points], [p[1] for p in points]),
        ).fetchone()
        q = covered_radius(r)
        outside = raw.execute(
            f"SELECT s.p[0], s.p[1] FROM {table} s WHERE (s.p[0] - %(x)s) * (s.p[0] - %(x)s) "
            "+ (s.p[1] - %(y)s) * (s.p[1] - %(y)s) > %(q2)s "
            "ORDER BY (s.p[0] - %(x)s) * (s.p[0] - %(x)s) + (s.p[1] - %(y)s) * (s.p[1] - %(y)s) "
            "DESC LIMIT 256",
            {"x": cx, "y": cy, "q2": q * q},
        ).fetchall()
        if not outside:
            return float(cx), float(cy), float(r)
        points.extend((float(x), float(y)) for x, y in outside)
    raise RuntimeError("the smallest enclosing circle did not converge")  # pragma: no cover


def split(
    conn: Any,
    workers: Workers,
    roots: list[tuple[float, float, float]],
    *,
    n_max: int,
    count: str,
    min_radius: float,
    alternate: bool,
    registry: CellRegistry | None = None,
    start_depths: list[int] | None = None,
    start_orientations: list[int] | None = None,
    progress: Progress = silent,
) -> tuple[list[sets.Leaf], list[LevelReport]]:
    """Grow the split tree from ``roots`` level by level; returns the cells kept.

    ``registry`` holds cells generated before (an update passes the cells it keeps), so
    that a child equal to one of them is not generated again. The member list of every
    cell kept is written to the workers' results table.
    """
    registry = registry if registry is not None else CellRegistry()
    depths = start_depths or [0] * len(roots)
    orients = start_orientations or [0] * len(roots)
    # Pending cells grouped by depth: all cells of a depth have the same radius in a build;
    # an update can start from roots of several depths, so group by (depth, radius).
    pending: dict[tuple[int, float], list[tuple[float, float, int]]] = {}
    for (x, y, r), d, o in zip(roots, depths, orients, strict=True):
        pending.setdefault((d, r), []).append((x, y, o))
        registry.add(r, x, y)
    cap = n_max + 1 if count == "images" else None
    keep_upto = n_max if count == "images" else None
    leaves: list[sets.Leaf] = []
    levels: list[LevelReport] = []
    while pending:
        depth, radius = min(pending)
        level = pending.pop((depth, radius))
        if depth > MAX_DEPTH:
            raise RuntimeError(f"split deeper than {MAX_DEPTH} levels")  # pragma: no cover
        started = time.perf_counter()
        ids = sets.reserve_ids(conn, len(level))
        circles = [Circle(x, y, radius, i) for (x, y, _), i in zip(level, ids, strict=True)]
        counts = workers.count(circles, cap=cap, keep_upto=keep_upto)
        r_child = child_radius(radius)
        full_lists: list[Circle] = []
        kept = n_split = 0
        for circle, (_, _, orientation), (n, f) in zip(circles, level, counts, strict=True):
            if n == 0:
                continue  # empty cells are dropped
            size = n if count == "images" else f
            if size <= n_max or r_child < min_radius:
                over = size > n_max
                leaves.append(sets.Leaf(circle, depth, orientation, over_limit=over))
                kept += 1
                if keep_upto is None or over:
                    full_lists.append(circle)
                continue
            n_split += 1
            child_orientation = other_orientation(orientation) if alternate else orientation
            for cx, cy in child_centres(circle.x, circle.y, radius, orientation):
                if registry.contains(r_child, cx, cy):
                    continue  # equal to a cell generated before: never stored twice
                registry.add(r_child, cx, cy)
                pending.setdefault((depth + 1, r_child), []).append((cx, cy, child_orientation))
        workers.keep(full_lists)
        report = LevelReport(
            depth, radius, len(circles), kept, n_split, time.perf_counter() - started
        )
        levels.append(report)
        note(
            progress,
            f"depth {depth}: radius {radius:,.0f} m, {len(circles)} cells, "
            f"{kept} kept, {n_split} split ({report.seconds:.1f} s)",
        )
    return leaves, levels


@writes
def build_dynamic(
    ws: Workspace, options: DynamicOptions, progress: Progress = silent, *, overwrite: bool = False
) -> BuildReport:
    """Build a new dynamic cell set of the workspace's collection (one transaction, refused
    if another build runs). Unless ``overwrite``, a current set that already is this build
    (same parameters, same images) is kept and reported with ``reused``.
    """
    options.validate()
    t0 = time.perf_counter()
    col, done = build.start(ws, "dynamic", options.params(), options.purpose, overwrite, progress)
    if done is not None:
        return done
    seconds: dict[str, float] = {}
    with build.staged(ws, col) as (pub, tmp):
        seconds["stage"] = time.perf_counter() - t0
        published, leaves, levels = _split_staged(ws, pub, col, tmp, options, seconds, progress)
    seconds["total"] = time.perf_counter() - t0
    return build.report_of(col.name, published, tmp.n_points, leaves, levels, seconds)


def _split_staged(
    ws: Workspace,
    pub: Any,
    col: Collection,
    tmp: Scratch,
    options: DynamicOptions,
    seconds: dict[str, float],
    progress: Progress,
) -> tuple[CellSet, list[sets.Leaf], list[LevelReport]]:
    assert tmp.points is not None
    if options.count == "features":
        has = pub.execute(f"SELECT bool_or(nf > 0) FROM {tmp.points}").fetchone()
        if not (has and has[0]):
            raise EmptyCollection(
                f"no image of collection '{col.name}' has features yet: extract them "
                "first, or count images"
            )
    t = time.perf_counter()
    x, y, r = root_circle(pub, tmp.points)
    # Every position in one place (one image, or photos sharing a GPS fix) gives a circle
    # of radius 0; no cell is smaller than the minimum radius (as in an update's roots).
    root = (x, y, max(r, options.min_radius))
    seconds["root"] = time.perf_counter() - t
    note(progress, f"{tmp.n_points:,} positions staged; root circle radius {root[2]:,.0f} m")
    t = time.perf_counter()
    pool = Workers(ws.engine, StagedPoints(tmp.points), tmp.results, options.connections)
    try:
        leaves, levels = split(
            pub,
            pool,
            [root],
            n_max=options.n_max,
            count=options.count,
            min_radius=options.min_radius,
            alternate=options.alternate,
            progress=progress,
        )
    finally:
        pool.close()
    seconds["split"] = time.perf_counter() - t
    t = time.perf_counter()
    params = {**options.params(), "root": {"x": root[0], "y": root[1], "radius_m": root[2]}}
    published = build.publish(pub, col, tmp, "dynamic", params, leaves, options.purpose)
    seconds["publish"] = time.perf_counter() - t
    return published, leaves, levels
