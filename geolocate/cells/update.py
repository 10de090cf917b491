"""Incremental update: fold images added since the current cell set into a new version.

The rule:

1. *New images* are the usable images of the collection that no cell of the current set
   lists.
2. Every cell whose circle contains a new image is *changed*: it is recounted (all images
   of the collection in its circle) and, if it now holds more than n_max, split by the
   same rules as a build (children get every image in their circle; empty children and
   children equal to an existing cell are dropped). Cells without new images are shared
   unchanged with the new version, so their indexes stay valid.
3. New images outside every cell get cells of their own: for a dynamic set, a new root —
   the smallest circle enclosing those images, orientation 0° — split by the same rules;
   for a fixed set, the grid cells (same grid) that contain them.

The result is a new version; ``changed`` in the report lists the cells added and removed
(the removed ones stay in the older versions). A full ``cells build`` is the reference:
an update of a dynamic set can differ from a rebuild where a new root was needed, or
where the tree would have split differently above the cells that changed.
"""

import time
from typing import Any

from sqlalchemy import Engine

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue.cellsets import CellSet
from geolocate.catalogue.collections import USABLE, Collection
from geolocate.cells import sets
from geolocate.cells.build import BuildReport, LevelReport, report_of, reused_report
from geolocate.cells.fixed import lattice_candidates
from geolocate.cells.geometry import CellRegistry
from geolocate.cells.points import Circle, ImagePoints, Workers, drop_stale_scratch
from geolocate.cells.points import scratch as make_scratch
from geolocate.cells.splitter import split
from geolocate.progress import Progress, note, silent
from geolocate.words import plural
from geolocate.workspace import Workspace, writes

UNLIMITED = 2**31 - 2


@writes
def update(ws: Workspace, progress: Progress = silent) -> BuildReport:
    """Add the collection's new images to its current cell set, as a new version."""
    t0 = time.perf_counter()
    engine = ws.engine
    with engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        with sets.build_lock(conn, col) as pub:
            current = cellsets.require_current(pub, col)
            drop_stale_scratch(pub, col.id)
            with make_scratch(engine, col.id, staged=False) as tmp:
                result = _update(engine, pub, col, current, tmp.results, progress)
    result.seconds["total"] = time.perf_counter() - t0
    return result


def _update(
    engine: Engine,
    pub: Any,
    col: Collection,
    current: CellSet,
    results: str,
    progress: Progress,
) -> BuildReport:
    new_table = results.replace("_results_", "_new_")
    pub.execute(
        f"CREATE UNLOGGED TABLE {new_table} AS WITH n AS ("
        f"SELECT id FROM images WHERE collection_id = %(c)s AND {USABLE} AND geom IS NOT NULL "
        "EXCEPT SELECT u.id FROM cell_set_cells sc "
        "JOIN cell_member_lists m ON m.cell_id = sc.cell_id, unnest(m.image_ids) AS u(id) "
        "WHERE sc.set_id = %(s)s) "
        "SELECT i.id, ST_X(i.geom) AS x, ST_Y(i.geom) AS y FROM images i JOIN n ON n.id = i.id",
        {"c": col.id, "s": current.id},
    )
    try:
        return _fold_in(engine, pub, col, current, results, new_table, progress)
    finally:
        pub.execute(f"DROP TABLE IF EXISTS {new_table}")


def _fold_in(
    engine: Engine,
    pub: Any,
    col: Collection,
    current: CellSet,
    results: str,
    new_table: str,
    progress: Progress,
) -> BuildReport:
    seconds: dict[str, float] = {}
    n_new = int(pub.execute(f"SELECT count(*) FROM {new_table}").fetchone()[0])
    cells = pub.execute(
        "SELECT cl.id, ST_X(cl.centre), ST_Y(cl.centre), cl.radius_m, cl.depth, cl.orientation "
        "FROM cell_set_cells sc JOIN cells cl ON cl.id = sc.cell_id WHERE sc.set_id = %s",
        (current.id,),
    ).fetchall()
    base_images = current.n_images
    if n_new == 0:
        note(progress, f"no new images: version {current.version} is up to date")
        report = reused_report(pub, col, current)  # nothing written
        report.changed = {"added": [], "removed": []}
        return report
    # Cells containing a new image (the exact membership test of the splitter).
    max_r = max(float(c[3]) for c in cells)
    affected = {
        int(r[0])
        for r in pub.execute(
            "SELECT DISTINCT cl.id FROM cell_set_cells sc JOIN cells cl ON cl.id = sc.cell_id "
            f"JOIN {new_table} n ON cl.centre && ST_MakeEnvelope(n.x - %(m)s, n.y - %(m)s, "
            "n.x + %(m)s, n.y + %(m)s, %(srid)s) "
            "WHERE sc.set_id = %(set)s AND (n.x - ST_X(cl.centre)) * (n.x - ST_X(cl.centre)) "
            "+ (n.y - ST_Y(cl.centre)) * (n.y - ST_Y(cl.centre)) "
            "<= (cl.radius_m + %(tol)s) * (cl.radius_m + %(tol)s)",
            {"m": max_r + 1.0, "srid": col.srid, "set": current.id, "tol": 0.001},
        )
    }
    uncovered_sql = (
        f"SELECT n.x, n.y FROM {new_table} n WHERE NOT EXISTS (SELECT 1 FROM cell_set_cells sc "
        "JOIN cells cl ON cl.id = sc.cell_id WHERE sc.set_id = %(set)s "
        "AND cl.centre && ST_MakeEnvelope(n.x - %(m)s, n.y - %(m)s, n.x + %(m)s, n.y + %(m)s, "
        "%(srid)s) AND (n.x - ST_X(cl.centre)) * (n.x - ST_X(cl.centre)) "
        "+ (n.y - ST_Y(cl.centre)) * (n.y - ST_Y(cl.centre)) "
        "<= (cl.radius_m + 0.001) * (cl.radius_m + 0.001))"
    )
    bind = {"m": max_r + 1.0, "srid": col.srid, "set": current.id}
    registry = CellRegistry()
    for _, x, y, r, _, _ in cells:
        registry.add(float(r), float(x), float(y))
    roots = [(float(c[1]), float(c[2]), float(c[3])) for c in cells if int(c[0]) in affected]
    depths = [int(c[4]) for c in cells if int(c[0]) in affected]
    orients = [int(c[5]) for c in cells if int(c[0]) in affected]
    pool = Workers(engine, ImagePoints(col.id, col.srid), results, 1)
    levels: list[LevelReport] = []
    try:
        if current.scheme == "dynamic":
            p = current.params
            uncovered = pub.execute(
                "SELECT ST_X(m.center), ST_Y(m.center), m.radius FROM ST_MinimumBoundingRadius("
                f"(SELECT ST_Collect(ST_MakePoint(u.x, u.y)) FROM ({uncovered_sql}) u)) m "
                "WHERE m.radius IS NOT NULL AND EXISTS (" + uncovered_sql + ")",
                bind,
            ).fetchone()
            if uncovered is not None:
                x, y, r = (float(v) for v in uncovered)
                roots.append((x, y, max(r, float(p["min_radius_m"]))))
                depths.append(0)
                orients.append(0)
            leaves, levels = split(
                pub,
                pool,
                roots,
                n_max=int(p["n_max"]),
                count=str(p["count"]),
                min_radius=float(p["min_radius_m"]),
                alternate=bool(p["alternate"]),
                registry=registry,
                start_depths=depths,
                start_orientations=orients,
                progress=progress,
            )
        else:
            radius, spacing = float(current.params["radius_m"]), float(current.params["spacing_m"])
            circles = [Circle(x, y, r) for x, y, r in roots]
            extra = lattice_candidates(pub, _inline(pub, uncovered_sql, bind), radius, spacing)
            circles += [c for c in extra if not registry.contains(c.radius, c.x, c.y)]
            ids = sets.reserve_ids(pub, len(circles))
            circles = [Circle(c.x, c.y, c.radius, i) for c, i in zip(circles, ids, strict=True)]
            counts = pool.count(circles, cap=None, keep_upto=UNLIMITED)
            leaves = [sets.Leaf(c, 0, 0) for c, (n, _) in zip(circles, counts, strict=True) if n]
    finally:
        pool.close()
    carried = [int(c[0]) for c in cells if int(c[0]) not in affected]
    with pub.transaction():
        published = sets.publish(
            pub,
            col,
            scheme=current.scheme,
            params=current.params,
            leaves=leaves,
            results=results,
            based_on=current,
            carried=carried,
            n_images=base_images + n_new,
        )
    note(
        progress,
        f"{plural(n_new, 'new image')}: {plural(len(affected), 'cell')} changed, "
        f"{plural(len(leaves), 'cell')} written",
    )
    report = report_of(col.name, published, base_images + n_new, leaves, levels, seconds)
    report.n_cells = len(carried) + len(leaves)
    report.changed = {
        "added": sorted(leaf.circle.id for leaf in leaves),
        "removed": sorted(affected),
    }
    return report


def _inline(pub: Any, sql: str, bind: dict[str, Any]) -> str:
    """``sql`` with its parameters bound as literals (to nest it in another statement)."""
    from psycopg import sql as psql

    return (
        psql.SQL(sql.replace("%(", "{").replace(")s", "}"))
        .format(**{k: psql.Literal(v) for k, v in bind.items()})
        .as_string(pub)
    )
