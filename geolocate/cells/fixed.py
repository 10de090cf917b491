"""The fixed-radius baseline: evenly sized overlapping cells on a square grid.

The earlier work (Zhang and Hallquist, the paper's [1]) splits the region into cells of
one radius. Centres lie on the grid ``(i * spacing, j * spacing)`` of the collection's
SRID — anchored at the SRID's origin, so that an update extends the same grid. The
default spacing r·√2 is the widest at which the circles still cover the plane; a wider
one is refused, as it would leave images in no cell. Cells without images are dropped.
"""

import math
import time
from typing import Any

from sqlalchemy import Engine

from geolocate.cells import sets
from geolocate.cells.points import Circle, Scratch, StagedPoints, Workers, drop_stale_scratch
from geolocate.cells.points import scratch as make_scratch
from geolocate.cells.splitter import BuildReport, Progress, report_of
from geolocate.errors import ConfigError, EmptyCollection

MAX_CELLS = 500_000
ALL = 2**31 - 1


def validate(radius: float | None, spacing: float | None) -> tuple[float, float]:
    if radius is None:
        raise ConfigError("--scheme fixed needs --radius (metres), e.g. --radius 2000")
    if not (radius > 0 and math.isfinite(radius)):
        raise ConfigError(f"--radius must be a positive number of metres, got {radius}")
    spacing = radius * math.sqrt(2) if spacing is None else spacing
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ConfigError(f"--spacing must be a positive number of metres, got {spacing}")
    if spacing > radius * math.sqrt(2) * (1 + 1e-12):
        raise ConfigError(
            f"--spacing {spacing:g} is wider than radius x sqrt(2) = {radius * math.sqrt(2):g}: "
            "the circles would leave gaps with images in no cell"
        )
    return float(radius), float(spacing)


def lattice_candidates(raw: Any, source_sql: str, radius: float, spacing: float) -> list[Circle]:
    """Grid centres whose circle may hold an image of ``source_sql`` (x, y columns)."""
    k = math.ceil(radius / spacing)
    n_squares = raw.execute(
        f"SELECT count(*) FROM (SELECT DISTINCT floor(x / %(s)s), floor(y / %(s)s) "
        f"FROM ({source_sql}) src) q",
        {"s": spacing},
    ).fetchone()[0]
    if n_squares * (k + 1) ** 2 > MAX_CELLS:
        raise ConfigError(
            f"a radius of {radius:g} m would make more than {MAX_CELLS:,} cells here: "
            "choose a larger --radius"
        )
    rows = raw.execute(
        "SELECT DISTINCT q.i + dx, q.j + dy FROM (SELECT DISTINCT floor(x / %(s)s)::bigint AS i, "
        f"floor(y / %(s)s)::bigint AS j FROM ({source_sql}) src) q, "
        "generate_series(-%(k)s, %(k)s + 1) dx, generate_series(-%(k)s, %(k)s + 1) dy",
        {"s": spacing, "k": k},
    ).fetchall()
    return [Circle(int(i) * spacing, int(j) * spacing, radius) for i, j in rows]


def build_fixed(
    engine: Engine,
    collection: str,
    *,
    radius: float | None,
    spacing: float | None = None,
    workers: int = 2,
    progress: Progress | None = None,
    purpose: str = "serving",
    extra_params: dict[str, Any] | None = None,
) -> BuildReport:
    """Build a new fixed-radius cell set of ``collection`` (one transaction).

    A ``baseline`` ``purpose`` writes a set that never becomes current (``evaluate
    --schemes``); ``extra_params`` are recorded in the set's params beside the build's own.
    """
    radius, spacing = validate(radius, spacing)
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    with engine.connect() as conn:
        col = sets.find_collection(conn, collection)
        with sets.build_lock(conn, col) as pub:
            drop_stale_scratch(pub, col.id)
            with make_scratch(engine, col.id, staged=True) as tmp:
                seconds["stage"] = time.perf_counter() - t0
                published, leaves = _build(
                    engine, pub, col, tmp, radius, spacing, workers, purpose, extra_params or {}
                )
                if progress:
                    progress(f"{len(leaves):,} fixed cells of radius {radius:,.0f} m")
    seconds["total"] = time.perf_counter() - t0
    return report_of(col.name, published, tmp.n_points, leaves, [], seconds)


def _build(
    engine: Engine,
    pub: Any,
    col: sets.CollectionRef,
    tmp: Scratch,
    radius: float,
    spacing: float,
    workers: int,
    purpose: str,
    extra_params: dict[str, Any],
) -> tuple[sets.SetRef, list[sets.Leaf]]:
    assert tmp.points is not None
    if tmp.n_points == 0:
        raise EmptyCollection(
            f"collection '{col.name}' has no images: ingest some, then build its cells"
        )
    source = f"SELECT p[0] AS x, p[1] AS y FROM {tmp.points}"
    candidates = lattice_candidates(pub, source, radius, spacing)
    ids = sets.reserve_ids(pub, len(candidates))
    circles = [Circle(c.x, c.y, c.radius, i) for c, i in zip(candidates, ids, strict=True)]
    pool = Workers(engine, StagedPoints(tmp.points), tmp.results, workers)
    try:
        counts = pool.count(circles, cap=None, keep_upto=ALL)
    finally:
        pool.close()
    leaves = [sets.Leaf(c, 0, 0) for c, (n, _) in zip(circles, counts, strict=True) if n > 0]
    with pub.transaction():
        published = sets.publish(
            pub,
            col,
            scheme="fixed",
            params={"radius_m": radius, "spacing_m": spacing, **extra_params},
            leaves=leaves,
            results=tmp.results,
            n_images=tmp.n_points,
            purpose=purpose,
        )
    return published, leaves
