"""Where the database is blind: the cell paper's Fig. 2 as set-based SQL.

Per query: the distance to its nearest database photo, one KNN (`<->`) probe of the GiST
index on images.geom each. Over an area (a region, or the plan's points each widened by
`within`): a grid of `resolution` m cells in the collection's SRID (each that touches the area); a
cell is uncovered
when no photo lies within `within` m of its centre (one ST_DWithin index probe per cell,
no Python loop). Uncovered cells are merged row by row into runs, the runs into polygons.
"Capture next" ranks the plan's points by the uncovered area within `within` m of each,
or for a region the centres of squares that each hold about that much area (one per
district, so that the list spreads), by the uncovered area in them; ties by the distance
to the nearest photo (the blindest first).
Plan points are ranked each on its own: two neighbours may count the same area.
"""

import math
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text

from geolocate.errors import ConfigError

MAX_CELLS = 25_000_000

QUERIES = """
SELECT q.n, q.lat, q.lon, nn.id, nn.d
FROM cov_queries q
LEFT JOIN LATERAL (
    SELECT i.id, ST_Distance(i.geom, q.g) AS d FROM images i
    WHERE i.collection_id = :c AND i.status <> 'failed'
    ORDER BY i.geom <-> q.g LIMIT 1
) nn ON true
ORDER BY q.n
"""

CELLS = """
CREATE TEMPORARY TABLE cov_cells ON COMMIT DROP AS
WITH box AS (
    SELECT g, floor(ST_XMin(g) / :r)::bigint AS i0, floor(ST_XMax(g) / :r)::bigint AS i1,
           floor(ST_YMin(g) / :r)::bigint AS j0, floor(ST_YMax(g) / :r)::bigint AS j1
    FROM cov_area
), cells AS (
    SELECT i, j, ST_SetSRID(ST_MakePoint((i + 0.5) * :r, (j + 0.5) * :r), :srid) AS p
    FROM box, generate_series(i0, i1) i, generate_series(j0, j1) j
    WHERE ST_Intersects(box.g, ST_MakeEnvelope(i * :r, j * :r, (i + 1) * :r, (j + 1) * :r, :srid))
)
SELECT i, j, p, NOT EXISTS (
    SELECT FROM images im
    WHERE im.collection_id = :c AND im.status <> 'failed' AND ST_DWithin(im.geom, cells.p, :w)
) AS uncovered
FROM cells
"""

# Runs of uncovered cells along each row (gaps and islands), then one union of the runs.
POLYGONS = """
CREATE TEMPORARY TABLE cov_uncovered ON COMMIT DROP AS
WITH runs AS (
    SELECT j, min(i) AS i0, max(i) AS i1
    FROM (SELECT i, j, i - row_number() OVER (PARTITION BY j ORDER BY i) AS island
          FROM cov_cells WHERE uncovered) u
    GROUP BY j, island
), merged AS (
    SELECT ST_Intersection(
               ST_Union(ST_MakeEnvelope(i0 * :r, j * :r, (i1 + 1) * :r, (j + 1) * :r, :srid)),
               (SELECT g FROM cov_area)) AS g
    FROM runs
)
SELECT row_number() OVER (ORDER BY ST_Area(d.geom) DESC, ST_XMin(d.geom), ST_YMin(d.geom))
           AS rank,
       d.geom AS g
FROM merged CROSS JOIN LATERAL ST_Dump(merged.g) d
WHERE GeometryType(d.geom) = 'POLYGON' AND ST_Area(d.geom) > 0
"""

CANDIDATES_PLAN = """
SELECT pt.source, pt.ordinal, ST_Transform(pt.geom_wgs84, :srid) AS p
FROM plan_points pt WHERE pt.plan_id = :plan
"""

# A region's candidates: squares of about the area a capture sees (side within * sqrt(pi),
# k cells), scored by the uncovered cells in them: one GROUP BY over the cells, no join.
# So that the list spreads over the region instead of crowding into its blindest corner,
# each district (m x m squares, about 4 x top districts over the area) offers one square,
# the fullest, nearest the district's centre on ties; then the blindest (farthest from
# any photo, looked up for these few only) lead among equals.
LATTICE_NEXT = """
WITH bins AS (
    SELECT div(i, :k) AS bi, div(j, :k) AS bj, count(*) AS n
    FROM cov_cells WHERE uncovered GROUP BY 1, 2
), best AS (
    SELECT DISTINCT ON (div(bi, :m), div(bj, :m)) bi, bj, n,
           ST_SetSRID(ST_MakePoint((bi + 0.5) * :k * :r, (bj + 0.5) * :k * :r), :srid) AS p
    FROM bins
    ORDER BY div(bi, :m), div(bj, :m), n DESC,
             abs(mod(bi, :m) - :m / 2.0) + abs(mod(bj, :m) - :m / 2.0), bj, bi
)
SELECT 'grid'::text, (row_number() OVER (ORDER BY bj DESC, bi))::integer,
       ST_Y(ST_Transform(p, 4326)), ST_X(ST_Transform(p, 4326)), n * :r * :r, ST_X(p), ST_Y(p)
FROM best
ORDER BY n DESC,
         (SELECT geom <-> best.p FROM images WHERE collection_id = :c AND status <> 'failed'
          ORDER BY geom <-> best.p LIMIT 1) DESC NULLS FIRST,
         bj DESC, bi
LIMIT :top
"""

NEXT = """
WITH candidates AS ({candidates})
SELECT k.source, k.ordinal, ST_Y(ST_Transform(k.p, 4326)), ST_X(ST_Transform(k.p, 4326)),
       count(*) * :r * :r AS gain_m2, ST_X(k.p), ST_Y(k.p)
FROM candidates k
JOIN cov_cells c ON c.uncovered AND ST_DWithin(c.p, k.p, :w)
GROUP BY k.source, k.ordinal, k.p
ORDER BY gain_m2 DESC,
         (SELECT min(i.geom <-> k.p) FROM (SELECT geom FROM images
          WHERE collection_id = :c AND status <> 'failed' ORDER BY geom <-> k.p LIMIT 1) i
         ) DESC NULLS FIRST,
         k.source, k.ordinal
LIMIT :top
"""


# Fig. 2 per source: the nearest photo taken at one of the plan's road (or grid) points,
# i.e. standing within PLAN_MATCH_M of such a point. The KNN scan walks outwards from the
# query until a photo passes the filter.
PLAN_MATCH_M = 2.0
BY_SOURCE = """
SELECT q.n, (
    SELECT ST_Distance(i.geom, q.g) FROM images i
    WHERE i.collection_id = :c AND i.status <> 'failed' AND EXISTS (
        SELECT FROM plan_points pt
        WHERE pt.plan_id = :plan AND pt.source = :source
          AND ST_DWithin(pt.geom, ST_Transform(i.geom_wgs84, pt.srid), :tol))
    ORDER BY i.geom <-> q.g LIMIT 1)
FROM cov_queries q ORDER BY q.n
"""


def nearest_by_source(conn: Connection, collection_id: int, plan_id: int) -> dict[str, list[Any]]:
    """Per query (as staged by `nearest`): the distance to the nearest photo of each source."""
    found = {}
    for source in ("road", "grid"):
        rows = conn.execute(
            text(BY_SOURCE),
            {"c": collection_id, "plan": plan_id, "source": source, "tol": PLAN_MATCH_M},
        ).all()
        found[source] = [r[1] for r in rows]
    return found


@dataclass(frozen=True)
class Area:
    """What coverage is measured over: a staged region, or a plan's points."""

    region: bool = False
    plan_id: int | None = None


def nearest(
    conn: Connection, collection_id: int, srid: int, cases: list[tuple[float, float]]
) -> list[dict[str, Any]]:
    """Per query (lat, lon): its nearest database photo and the distance to it (m)."""
    conn.execute(text("DROP TABLE IF EXISTS pg_temp.cov_queries"))
    conn.execute(
        text(
            "CREATE TEMPORARY TABLE cov_queries ON COMMIT DROP AS "
            "SELECT n::integer AS n, lat, lon, "
            "ST_Transform(ST_SetSRID(ST_MakePoint(lon, lat), 4326), :srid) AS g "
            "FROM unnest(CAST(:lat AS float8[]), CAST(:lon AS float8[])) "
            "WITH ORDINALITY AS u(lat, lon, n)"
        ),
        {"srid": srid, "lat": [c[0] for c in cases], "lon": [c[1] for c in cases]},
    )
    found = conn.execute(text(QUERIES), {"c": collection_id}).all()
    return [{"lat": r[1], "lon": r[2], "nearest_image_id": r[3], "distance_m": r[4]} for r in found]


def prepare_area(conn: Connection, srid: int, area: Area, within_m: float) -> float:
    """The temporary table cov_area(g) in the collection's SRID; returns its area in m²."""
    conn.execute(text("DROP TABLE IF EXISTS pg_temp.cov_area"))
    if area.region:
        sql = "SELECT ST_MakeValid(ST_Transform(ST_Union(geom), :srid)) AS g FROM cov_region"
    else:
        sql = (
            "SELECT ST_Buffer(ST_Collect(ST_Transform(geom_wgs84, :srid)), :w) AS g "
            "FROM plan_points WHERE plan_id = :plan"
        )
    conn.execute(
        text(f"CREATE TEMPORARY TABLE cov_area ON COMMIT DROP AS {sql}"),
        {"srid": srid, "w": within_m, "plan": area.plan_id},
    )
    size = conn.execute(text("SELECT ST_Area(g) FROM cov_area")).scalar_one()
    if not size or size < 1.0:
        what = "the region has zero area" if area.region else "the plan has no points"
        raise ConfigError(f"{what}: nothing to measure coverage over")
    return float(size)


def uncovered(
    conn: Connection,
    collection_id: int,
    srid: int,
    area: Area,
    within_m: float,
    resolution_m: float,
    top: int,
) -> dict[str, Any]:
    """Grid the area, find and merge its uncovered cells, rank where to capture next."""
    size = prepare_area(conn, srid, area, within_m)
    if size / resolution_m**2 > MAX_CELLS:
        raise ConfigError(
            f"the area ({size / 1e6:,.1f} km²) would make about {size / resolution_m**2:,.0f} "
            f"cells of {resolution_m:g} m, over {MAX_CELLS:,}: raise --resolution"
        )
    params = {"c": collection_id, "srid": srid, "r": resolution_m, "w": within_m}
    for table in ("cov_uncovered", "cov_cells"):
        conn.execute(text(f"DROP TABLE IF EXISTS pg_temp.{table}"))
    conn.execute(text(CELLS), params)
    conn.execute(text("CREATE INDEX ON cov_cells USING gist (p) WHERE uncovered"))
    conn.execute(text("ANALYZE cov_cells"))
    n_cells, n_uncovered = conn.execute(
        text("SELECT count(*), count(*) FILTER (WHERE uncovered) FROM cov_cells")
    ).one()
    conn.execute(text(POLYGONS), params)
    # The collection's latest gaps, for gis.coverage: replaced by each measurement.
    conn.execute(text("DELETE FROM coverage_gaps WHERE collection_id = :c"), params)
    conn.execute(
        text(
            "INSERT INTO coverage_gaps (collection_id, plan_id, within_m, rank, area_m2, "
            "geom_wgs84) SELECT :c, :plan, :w, rank, ST_Area(g), ST_Transform(g, 4326) "
            "FROM cov_uncovered"
        ),
        {**params, "plan": area.plan_id},
    )
    polygons = conn.execute(
        text(
            "SELECT rank, ST_Area(g), ST_AsGeoJSON(ST_Transform(g, 4326), 7), "
            "ST_AsGeoJSON(g, 2) FROM cov_uncovered ORDER BY rank"
        )
    ).all()
    if area.plan_id is not None:
        ranked = conn.execute(
            text(NEXT.format(candidates=CANDIDATES_PLAN)),
            {**params, "plan": area.plan_id, "top": top},
        ).all()
    else:
        k = max(1, round(within_m * math.sqrt(math.pi) / resolution_m))
        m = max(1, round(math.sqrt(size / (4 * top)) / (k * resolution_m)))
        ranked = conn.execute(text(LATTICE_NEXT), {**params, "k": k, "m": m, "top": top}).all()
    outline = conn.execute(text("SELECT ST_AsGeoJSON(g, 2) FROM cov_area")).scalar_one()
    cell_m2 = resolution_m**2
    return {
        "area_m2": size,
        "n_cells": int(n_cells),
        "n_uncovered_cells": int(n_uncovered),
        "uncovered_share": n_uncovered / n_cells if n_cells else 0.0,
        "uncovered_m2_grid": n_uncovered * cell_m2,
        "polygons": [
            {"rank": int(r[0]), "area_m2": float(r[1]), "geojson": r[2], "local": r[3]}
            for r in polygons
        ],
        "capture_next": [
            {
                "source": r[0],
                "ordinal": int(r[1]),
                "lat": r[2],
                "lon": r[3],
                "gain_m2": float(r[4]),
                "local": [r[5], r[6]],
            }
            for r in ranked
        ],
        "outline_local": outline,
    }


def sample_images(
    conn: Connection, collection_id: int, margin_m: float, limit: int
) -> list[tuple[float, float]]:
    """Up to about `limit` photo positions (SRID metres) in the area and `margin_m` around
    it, to draw: every k-th by id, so the same photos each time."""
    where = (
        "collection_id = :c AND status <> 'failed' "
        "AND ST_DWithin(geom, (SELECT g FROM cov_area), :m)"
    )
    params = {"c": collection_id, "m": margin_m}
    total = conn.execute(text(f"SELECT count(*) FROM images WHERE {where}"), params).scalar_one()
    step = max(1, -(-int(total) // limit))
    found = conn.execute(
        text(f"SELECT ST_X(geom), ST_Y(geom) FROM images WHERE {where} AND id % :s = 0"),
        {**params, "s": step},
    ).all()
    return [(float(r[0]), float(r[1])) for r in found]
