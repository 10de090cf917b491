"""Points along roads, every `spacing` metres, in SQL (the cell paper's Fig. 3a).

The roads are noded (split where they cross or touch, a road ending within SNAP_M of
another counting as touching it) and merged back between junctions,
so each edge runs from a junction or dead end to the next. An edge of length L gets
ceil(L / spacing) equal steps (at most `spacing` apart, give or take a centimetre of
reprojection) with points at both ends, so a
junction is one point shared by every edge that meets there. Points closer than
spacing / 2 (roads side by side, short edges) are one DBSCAN cluster (minpoints 1): two
points of different clusters are farther apart than eps, so keeping one point per
cluster leaves no pair closer than spacing / 2. The kept point is the one shared by most
edges (a junction), then the westmost, so a re-run keeps the same points.
"""

from sqlalchemy import Connection, text

from geolocate.errors import ConfigError
from geolocate.plan.store import Plan

# A road that ends within SNAP_M of another meets it: hand-drawn or reprojected lines miss
# by millimetres, and without a shared vertex ST_Node would not split the other road there.
SNAP_M = 0.5

LINES = [
    """CREATE TEMPORARY TABLE plan_lines ON COMMIT DROP AS
    SELECT ST_Transform(d.geom, :srid) AS g
    FROM plan_roads r CROSS JOIN LATERAL ST_Dump(r.geom) d""",
    """CREATE TEMPORARY TABLE plan_ends ON COMMIT DROP AS
    SELECT ST_StartPoint(g) AS p FROM plan_lines UNION SELECT ST_EndPoint(g) FROM plan_lines""",
    "CREATE INDEX ON plan_ends USING gist (p)",
    "ANALYZE plan_ends",
]

EDGES = """
CREATE TEMPORARY TABLE plan_edges ON COMMIT DROP AS
WITH snapped AS (
    SELECT coalesce(ST_Snap(l.g, (SELECT ST_Collect(e.p) FROM plan_ends e
                                  WHERE ST_DWithin(e.p, l.g, :snap)), :snap), l.g) AS g
    FROM plan_lines l
)
SELECT g, greatest(1, ceil((ST_Length(g) - 0.01) / :spacing))::integer AS n
FROM (SELECT (ST_Dump(ST_LineMerge(ST_Node(ST_Collect(g))))).geom AS g FROM snapped) e
WHERE ST_Length(g) > 0
"""

POINTS = """
WITH raw AS (
    SELECT ST_SnapToGrid(ST_LineInterpolatePoint(g, i::double precision / n), 0.01) AS p
    FROM plan_edges CROSS JOIN LATERAL generate_series(0, n) i
), shared AS (
    SELECT p, count(*) AS k FROM raw GROUP BY p
), clustered AS (
    SELECT p, k, ST_ClusterDBSCAN(p, eps => :spacing / 2.0, minpoints => 1) OVER () AS c
    FROM shared
), kept AS (
    SELECT DISTINCT ON (c) p FROM clustered ORDER BY c, k DESC, ST_X(p), ST_Y(p)
)
INSERT INTO plan_points (plan_id, srid, source, ordinal, geom_wgs84)
SELECT :plan, :srid, 'road', row_number() OVER (ORDER BY ST_Y(p) DESC, ST_X(p)),
       ST_Transform(p, 4326)
FROM kept
"""


def road_points(conn: Connection, plan: Plan, spacing_m: float, max_points: int) -> int:
    """Replace the plan's road points (and its grid, which was kept away from them)."""
    if conn.execute(text("SELECT count(*) FROM plan_roads")).scalar_one() == 0:
        raise ConfigError("the roads file has no lines")
    for table in ("plan_edges", "plan_ends", "plan_lines"):
        conn.execute(text(f"DROP TABLE IF EXISTS pg_temp.{table}"))
    for statement in LINES:
        conn.execute(text(statement), {"srid": plan.srid})
    conn.execute(text(EDGES), {"spacing": spacing_m, "snap": SNAP_M})
    upper = conn.execute(text("SELECT coalesce(sum(n + 1), 0) FROM plan_edges")).scalar_one()
    if upper == 0:
        raise ConfigError("the roads have no length: give lines with two distinct positions")
    if upper > max_points:
        raise ConfigError(
            f"the roads would make up to {upper:,} points at {spacing_m:g} m, over "
            f"--max-points {max_points:,}: raise --max-points or --spacing"
        )
    conn.execute(text("DELETE FROM plan_points WHERE plan_id = :p"), {"p": plan.id})
    made = conn.execute(
        text(POINTS), {"spacing": spacing_m, "srid": plan.srid, "plan": plan.id}
    ).rowcount
    return int(made)
