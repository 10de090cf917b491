"""The fixed-radius baseline: evenly sized overlapping cells on a square grid.

The earlier work (Zhang and Hallquist, the paper's [1]) splits the region into cells of
one radius. Centres lie on the grid ``(i * spacing, j * spacing)`` of the collection's
SRID — anchored at the SRID's origin, so that an update extends the same grid. The
default spacing r·√2 is the widest at which the circles still cover the plane; a wider
one is refused, as it would leave images in no cell. Cells without images are dropped.
"""

import math
import time
from dataclasses import dataclass, field
from typing import Any

from geolocate.cells import build, sets
from geolocate.cells.build import BuildReport
from geolocate.cells.geometry import grid_offsets
from geolocate.cells.points import Circle, Scratch, StagedPoints, Workers
from geolocate.errors import InvalidOption
from geolocate.progress import Progress, note, silent
from geolocate.workspace import Workspace, writes

MAX_CELLS = 500_000
ALL = 2**31 - 1


@dataclass(frozen=True)
class FixedOptions:
    """A fixed-radius grid build (the baseline)."""

    radius: float | None = None  # metres; required
    spacing: float | None = None  # metres; None: radius x sqrt(2), the widest without gaps
    connections: int = 2  # database connections counting members in parallel
    purpose: str = "serving"
    extra_params: dict[str, Any] = field(default_factory=dict)

    def resolved(self) -> tuple[float, float]:
        """(radius, spacing), checked."""
        radius = self.radius
        if radius is None:
            raise InvalidOption("radius", None, "is needed by the fixed scheme (metres, e.g. 2000)")
        if not (radius > 0 and math.isfinite(radius)):
            raise InvalidOption("radius", radius, "must be a positive number of metres")
        spacing = radius * math.sqrt(2) if self.spacing is None else self.spacing
        if not (spacing > 0 and math.isfinite(spacing)):
            raise InvalidOption("spacing", spacing, "must be a positive number of metres")
        if spacing > radius * math.sqrt(2) * (1 + 1e-12):
            raise InvalidOption(
                "spacing",
                spacing,
                f"is wider than radius x sqrt(2) = {radius * math.sqrt(2):g}: "
                "the circles would leave gaps with images in no cell",
            )
        if self.connections < 1:
            raise InvalidOption("connections", self.connections, "must be at least 1")
        return float(radius), float(spacing)


def lattice_candidates(raw: Any, source_sql: str, radius: float, spacing: float) -> list[Circle]:
    """Grid centres whose circle may hold an image of ``source_sql`` (x, y columns)."""
    offsets = grid_offsets(radius, spacing)
    n_squares = raw.execute(
        f"SELECT count(*) FROM (SELECT DISTINCT floor(x / %(s)s), floor(y / %(s)s) "
        f"FROM ({source_sql}) src) q",
        {"s": spacing},
    ).fetchone()[0]
    # about (k + 1)^2 distinct cells per occupied square, for k = ceil(radius / spacing)
    if n_squares * (len(offsets) // 2) ** 2 > MAX_CELLS:
        raise InvalidOption(
            "radius", radius, f"would make more than {MAX_CELLS:,} cells here: choose a larger one"
        )
    rows = raw.execute(
        "SELECT DISTINCT q.i + dx, q.j + dy FROM (SELECT DISTINCT floor(x / %(s)s)::bigint AS i, "
        f"floor(y / %(s)s)::bigint AS j FROM ({source_sql}) src) q, "
        "generate_series(%(lo)s::int, %(hi)s::int) dx, "
        "generate_series(%(lo)s::int, %(hi)s::int) dy",
        {"s": spacing, "lo": offsets.start, "hi": offsets.stop - 1},
    ).fetchall()
    return [Circle(int(i) * spacing, int(j) * spacing, radius) for i, j in rows]


@writes
def build_fixed(
    ws: Workspace, options: FixedOptions, progress: Progress = silent, *, overwrite: bool = False
) -> BuildReport:
    """Build a new fixed-radius cell set of the workspace's collection (one transaction).

    Unless ``overwrite``, a current set that already is this grid over the same images is
    kept and reported with ``reused``.
    """
    radius, spacing = options.resolved()
    params = {"radius_m": radius, "spacing_m": spacing, **options.extra_params}
    t0 = time.perf_counter()
    col, done = build.start(ws, "fixed", params, options.purpose, overwrite, progress)
    if done is not None:
        return done
    seconds: dict[str, float] = {}
    with build.staged(ws, col) as (pub, tmp):
        seconds["stage"] = time.perf_counter() - t0
        leaves = _grid(ws, pub, tmp, radius, spacing, options.connections)
        published = build.publish(pub, col, tmp, "fixed", params, leaves, options.purpose)
        note(progress, f"{len(leaves):,} fixed cells of radius {radius:,.0f} m")
    seconds["total"] = time.perf_counter() - t0
    return build.report_of(col.name, published, tmp.n_points, leaves, [], seconds)


def _grid(
    ws: Workspace, pub: Any, tmp: Scratch, radius: float, spacing: float, connections: int
) -> list[sets.Leaf]:
    """The non-empty grid cells over the staged positions (member lists in tmp.results)."""
    assert tmp.points is not None
    source = f"SELECT p[0] AS x, p[1] AS y FROM {tmp.points}"
    candidates = lattice_candidates(pub, source, radius, spacing)
    ids = sets.reserve_ids(pub, len(candidates))
    circles = [Circle(c.x, c.y, c.radius, i) for c, i in zip(candidates, ids, strict=True)]
    pool = Workers(ws.engine, StagedPoints(tmp.points), tmp.results, connections)
    try:
        counts = pool.count(circles, cap=None, keep_upto=ALL)
    finally:
        pool.close()
    return [sets.Leaf(c, 0, 0) for c, (n, _) in zip(circles, counts, strict=True) if n > 0]
